/* The lock-free handoff between the 1 kHz tick (C, no Python in it) and the policy (Python,
   in a thread of its own), shared by the real-time thread (servo_rt.c) and the HD servo
   callback (servo_hd.c).

   Every `period` ticks the tick publishes the measured S_res through a seqlock (req_seq, odd
   while being written) and wakes the policy with a semaphore (rt_wait); the policy's answer
   (the command x for frame k0 + period - 1 and its predictions) comes back through a second
   seqlock (ans_seq) and is taken at tick k0 + delta, or when it comes if later (counted as a
   late prediction); until then the previous command goes on. A request still unanswered at
   the next one is a policy miss. Python asks the loop to end (stop) or says the policy raised
   (policy_failed: the watchdog's damped hold from the next tick). */

#ifndef BIL_SERVO_HANDOFF_H
#define BIL_SERVO_HANDOFF_H

#include <stdint.h>
#include <string.h>
#include <time.h>

typedef struct {
  /* C -> Python: the latest request */
  uint64_t req_seq; /* seqlock: odd while being written */
  int64_t req_k;
  double s_res[9];
  /* Python -> C: the answer to request ans_k */
  uint64_t ans_seq;
  int64_t ans_k;
  double x_next[9];
  double pred[18];
  /* control, counters */
  int32_t stop, policy_failed, period, delta, npred, fifo;
  int64_t nticks, tick, requests, policy_misses, late;
  int64_t *start_ns;   /* (nticks) start time of tick k (CLOCK_MONOTONIC, ns) */
  int64_t *taken_tick; /* (nticks / period + 1) tick at which request i's answer was taken, -1 */
  void *wake;          /* sem_t, made by rt_init */
  void *thread;        /* pthread_t (the real-time thread only) */
  const void *job;     /* FrJob (the real-time thread only) */
} RtShared;

/* The tick's side of the handoff: the commands the hold moves between, the prediction taken,
   the tick of the pending request. */
typedef struct {
  double xp[9], xn[9], pred[18];
  int64_t k0;
  int pending;
} Handoff;

static inline int64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

/* Before the first tick: the command rests at cmd0 (the start pose) until the first answer. */
static inline void handoff_init(Handoff *ho, const double cmd0[9]) {
  memcpy(ho->xn, cmd0, sizeof ho->xn);
  memcpy(ho->xp, cmd0, sizeof ho->xp);
  ho->k0 = 0;
  ho->pending = 0;
}

/* Tick k's part of the handoff: publish S_res (of frame k - 1) every period ticks, take the
   answer from k0 + delta on. Returns the prediction taken at this tick (what the watchdog
   checks), NULL if none. */
static inline const double *handoff_tick(RtShared *sh, Handoff *ho, int64_t k, const double theta[3],
                                         const double omega[3], const double tau_res[3], void (*wake)(void *)) {
  const int P = sh->period, delta = sh->delta;
  if (k % P == 0) {
    if (ho->pending) sh->policy_misses++;
    memcpy(ho->xp, ho->xn, sizeof ho->xp); /* the last command goes on until the new one is taken */
    __atomic_store_n(&sh->req_seq, sh->req_seq + 1, __ATOMIC_RELEASE);
    __atomic_thread_fence(__ATOMIC_SEQ_CST);
    sh->req_k = k;
    memcpy(sh->s_res, theta, 3 * sizeof(double));
    memcpy(sh->s_res + 3, omega, 3 * sizeof(double));
    memcpy(sh->s_res + 6, tau_res, 3 * sizeof(double));
    __atomic_store_n(&sh->req_seq, sh->req_seq + 1, __ATOMIC_RELEASE);
    wake(sh->wake);
    ho->k0 = k;
    ho->pending = 1;
    sh->requests++;
  }
  if (!(ho->pending && k - ho->k0 >= delta)) return NULL;
  const uint64_t a = __atomic_load_n(&sh->ans_seq, __ATOMIC_ACQUIRE);
  if ((a & 1) || sh->ans_k != ho->k0) return NULL;
  double x[9], p[18];
  memcpy(x, sh->x_next, sizeof x);
  memcpy(p, sh->pred, sizeof p);
  __atomic_thread_fence(__ATOMIC_ACQUIRE);
  if (__atomic_load_n(&sh->ans_seq, __ATOMIC_ACQUIRE) != a) return NULL; /* torn: try at the next tick */
  memcpy(ho->xn, x, sizeof ho->xn);
  memcpy(ho->pred, p, sizeof ho->pred);
  ho->pending = 0;
  if (k - ho->k0 > delta) sh->late++;
  sh->taken_tick[ho->k0 / P] = k;
  return ho->pred;
}

#endif
