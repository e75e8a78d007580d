/* The servo tick in real time: a C thread on absolute clock_nanosleep deadlines.

   sim-realtime runs fr_tick (the batch runner's tick, fastloop.c) once per millisecond of
   the wall clock, in its own thread, with no Python in it; the policy runs in Python beside
   it and exchanges S_res and commands through the handoff of servo_handoff.h. Tick start
   times (CLOCK_MONOTONIC, ns) go to start_ns for the timing figures. */

#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <semaphore.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fastloop.h"
#include "servo_handoff.h"

static void post(void *sem) { sem_post((sem_t *)sem); }

/* Sleep until the absolute deadline next + 1 ms (next advanced in place). */
static void next_period(struct timespec *next) {
  next->tv_nsec += 1000000;
  if (next->tv_nsec >= 1000000000L) {
    next->tv_nsec -= 1000000000L;
    next->tv_sec += 1;
  }
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, next, NULL) == EINTR) {
  }
}

static void *rt_main(void *arg) {
  RtShared *sh = (RtShared *)arg;
  const FrJob *j = (const FrJob *)sh->job;
  FrEnv *s = j->env;
  Handoff ho;
  handoff_init(&ho, s->cmd); /* the start pose until the first command */
  struct timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (int64_t k = 0; k < sh->nticks; k++) {
    next_period(&next);
    sh->start_ns[k] = now_ns();
    if (__atomic_load_n(&sh->stop, __ATOMIC_ACQUIRE)) break;
    if (__atomic_load_n(&sh->policy_failed, __ATOMIC_ACQUIRE) && !s->wd.stopped) {
      s->wd.stopped = 1; /* reason WD_NONE: Python words it ("policy raised ...") */
      s->wd.stop_step = k;
    }
    const double *check = handoff_tick(sh, &ho, k, s->theta, s->omega, s->tau_res, post);
    const FrHold h = {ho.xp, ho.xn, (int)(k - ho.k0), sh->period, sh->delta, check, sh->npred};
    fr_tick(j, 0, (int)k, &h);
    __atomic_store_n(&sh->tick, k + 1, __ATOMIC_RELEASE);
  }
  sem_post((sem_t *)sh->wake); /* let the policy thread see the end */
  return NULL;
}

/* Make the semaphore that wakes the policy thread; 0 on success. */
int rt_init(RtShared *sh) {
  if (sh->wake) return 0;
  sem_t *sem = (sem_t *)malloc(sizeof(sem_t));
  if (!sem || sem_init(sem, 0, 0) != 0) {
    free(sem);
    return -1;
  }
  sh->wake = sem;
  return 0;
}

/* Start a thread running fn(arg) at SCHED_FIFO 50 when allowed (*fifo says which); 0 on success. */
int rt_spawn(pthread_t *th, void *(*fn)(void *), void *arg, int32_t *fifo) {
  pthread_attr_t attr;
  pthread_attr_init(&attr);
  struct sched_param prm = {.sched_priority = 50};
  pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
  pthread_attr_setschedpolicy(&attr, SCHED_FIFO);
  pthread_attr_setschedparam(&attr, &prm);
  *fifo = pthread_create(th, &attr, fn, arg) == 0;
  pthread_attr_destroy(&attr);
  if (!*fifo && pthread_create(th, NULL, fn, arg) != 0) return -2; /* not allowed: SCHED_OTHER */
  return 0;
}

/* Start the loop thread (SCHED_FIFO 50 when allowed: sh->fifo says which); 0 on success. */
int rt_start(RtShared *sh) {
  pthread_t *th = (pthread_t *)malloc(sizeof(pthread_t));
  if (!th || rt_init(sh) != 0) return -1;
  sh->thread = th;
  return rt_spawn(th, rt_main, sh, &sh->fifo);
}

/* Wait up to timeout_s for a request (or the end); 1 if woken, 0 on timeout. */
int rt_wait(RtShared *sh, double timeout_s) {
  struct timespec t;
  clock_gettime(CLOCK_REALTIME, &t);
  const long ns = (long)(timeout_s * 1e9);
  t.tv_sec += ns / 1000000000L;
  t.tv_nsec += ns % 1000000000L;
  if (t.tv_nsec >= 1000000000L) {
    t.tv_nsec -= 1000000000L;
    t.tv_sec += 1;
  }
  return sem_timedwait((sem_t *)sh->wake, &t) == 0;
}

/* Wait for the loop thread to end. */
int rt_join(RtShared *sh) {
  if (!sh->thread) return -1;
  pthread_join(*(pthread_t *)sh->thread, NULL);
  free(sh->thread);
  sh->thread = NULL;
  return 0;
}

/* Free the semaphore, once no thread waits on it any more (after rt_join and the policy's end). */
void rt_free(RtShared *sh) {
  if (!sh->wake) return;
  sem_destroy((sem_t *)sh->wake);
  free(sh->wake);
  sh->wake = NULL;
}

int64_t rt_now_ns(void) { return now_ns(); }

/* sim-realtime teleoperation: fl_tick (the batch teleop loop's tick, the 4ch law and the
   virtual operator in C) once per millisecond of the wall clock, env 0 of sh->job (an FlJob). */
static void *rt_teleop_main(void *arg) {
  RtShared *sh = (RtShared *)arg;
  const FlJob *j = (const FlJob *)sh->job;
  FlEnv st;
  fl_begin(j, 0, &st);
  int64_t stop_at = -1; /* after a watchdog stop: the damped hold, then the end */
  struct timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (int64_t k = 0; k < sh->nticks && !(stop_at >= 0 && k >= stop_at); k++) {
    next_period(&next);
    sh->start_ns[k] = now_ns();
    if (__atomic_load_n(&sh->stop, __ATOMIC_ACQUIRE)) break;
    fl_tick(j, 0, (int)k, &st);
    __atomic_store_n(&sh->tick, k + 1, __ATOMIC_RELEASE);
    if (stop_at < 0 && j->wd_state && (j->wd_state[0].stopped | j->wd_state[1].stopped))
      stop_at = k + 1 + j->wd_hold_ticks;
  }
  __atomic_store_n(&sh->stop, 1, __ATOMIC_RELEASE); /* the end, whatever ended it */
  return NULL;
}

/* Start the teleoperation loop thread (as rt_start); 0 on success. */
int rt_start_teleop(RtShared *sh) {
  pthread_t *th = (pthread_t *)malloc(sizeof(pthread_t));
  if (!th) return -1;
  sh->thread = th;
  return rt_spawn(th, rt_teleop_main, sh, &sh->fifo);
}
