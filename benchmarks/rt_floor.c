/* The platform's floor for a 1 kHz real-time thread (benchmarks/realtime_speed.py --floor):
   a thread that does nothing but wait on the same absolute clock_nanosleep deadlines as the
   servo thread (sim/servo_rt.c), at the same SCHED_FIFO 50 where allowed, with its memory
   locked. Whatever late ticks it sees are the machine's (scheduler, hypervisor, interrupts),
   not the servo tick's work. Prints one line of JSON: ticks, deadline misses (a tick starting
   more than 1 ms after t0 + k ms, as runtime/timing.py counts them), period p50/p99/max [µs],
   and the scheduling it got.

   cc -O2 -o rt_floor rt_floor.c -lpthread -lm;  ./rt_floor SECONDS */

#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <time.h>

static int64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static int cmp(const void *a, const void *b) {
  const double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  const long n = argc > 1 ? (long)(atof(argv[1]) * 1000) : 10000;
  if (n < 2) return 2;
  int64_t *start = calloc((size_t)n, sizeof *start);
  double *period = calloc((size_t)n, sizeof *period);
  if (!start || !period) return 1;
  for (long k = 0; k < n; k++) start[k] = period[k] = 0; /* touched before the loop */
  const int locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
  struct sched_param prm = {.sched_priority = 50};
  const int fifo = pthread_setschedparam(pthread_self(), SCHED_FIFO, &prm) == 0;
  const int64_t t0 = now_ns() + 1000000;
  long misses = 0;
  for (long k = 0; k < n; k++) {
    const int64_t due = t0 + k * 1000000;
    struct timespec ts = {.tv_sec = due / 1000000000, .tv_nsec = due % 1000000000};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
    start[k] = now_ns();
    if (start[k] - due > 1000000) misses++;
  }
  for (long k = 1; k < n; k++) period[k - 1] = (double)(start[k] - start[k - 1]) / 1e3;
  qsort(period, (size_t)(n - 1), sizeof *period, cmp);
  const double p50 = period[(long)(0.50 * (n - 2))], p99 = period[(long)(0.99 * (n - 2))], mx = period[n - 2];
  printf("{\"ticks\": %ld, \"deadline_misses\": %ld, \"period_p50_us\": %.1f, \"period_p99_us\": %.1f, "
         "\"period_max_us\": %.0f, \"scheduling\": \"%s%s\"}\n",
         n, misses, p50, p99, mx, fifo ? "SCHED_FIFO 50" : "SCHED_OTHER", locked ? ", mlockall" : "");
  return 0;
}
