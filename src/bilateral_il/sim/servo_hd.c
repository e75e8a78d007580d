/* The 1 kHz tick on real Touch devices, in C: a callback registered with OpenHaptics'
   hdScheduleAsynchronous, so no Python runs inside the HD servo loop.

   libHD.so is not linked: hs_open resolves the HD calls with dlopen/dlsym on the library
   HDLibrary (devices/hdapi.py) loaded, by the same path, so the test stand-in serves too.
   Python (runtime/hdservo.py) opens the devices, fills the HdServo, schedules it (hs_start),
   waits (switching force off itself if the ticks stop) and reads the preallocated record.

   Each call of the callback, one tick (the session of runtime/session.py, its order kept):
     hdBeginFrame on every device, HD_CURRENT_JOINT_ANGLES, the joint map θ = A q;
     priming (prime_ticks, force off, zero torque): the at-rest check, and at its last tick
       hdCheckCalibration on every device, then the estimator reset and hdEnable(HD_FORCE_OUTPUT);
     a controlled tick: the law of servo_law.h (4ch for two devices; for one the command
       follower with the policy handoff of servo_handoff.h and the policy latency δ), the
       watchdog and its damped hold, the ramp-in of the torque scale, the torque map
       τ_hd [mN m] = 1000 Aᵀ τ clipped per motor, HD_CURRENT_JOINT_TORQUE, the record;
     the last tick (duration over, hold_ticks after a watchdog stop, a stop request from
       Python, a failed check): zero torque and hdDisable(HD_FORCE_OUTPUT) on every device;
     hdEndFrame on every device, then hdGetError: an error (a device stopped answering)
       zeroes every motor, switches force output off and ends the callback (HD_CALLBACK_DONE). */

#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <semaphore.h>
#include <string.h>

#include "servo_hd.h"

#define HD_SUCCESS 0x0000
#define HD_CALLBACK_DONE 0u
#define HD_CALLBACK_CONTINUE 1u
#define HD_CURRENT_JOINT_ANGLES 0x2100
#define HD_CURRENT_JOINT_TORQUE 0x2703
#define HD_FORCE_OUTPUT 0x4000
#define HD_CALIBRATION_OK 0x5000
#define HD_MAX_SCHEDULER_PRIORITY 0xFFFF

/* Resolve the HD calls from `path` (the library HDLibrary loaded); 0, or the index + 1 of the
   first missing symbol (-1: the library would not open). */
int hs_open(HdServo *s, const char *path) {
  s->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
  if (!s->lib) return -1;
  struct {
    const char *name;
    void **slot;
  } fns[] = {
    {"hdBeginFrame", (void **)&s->hdBeginFrame},
    {"hdEndFrame", (void **)&s->hdEndFrame},
    {"hdMakeCurrentDevice", (void **)&s->hdMakeCurrentDevice},
    {"hdEnable", (void **)&s->hdEnable},
    {"hdDisable", (void **)&s->hdDisable},
    {"hdGetDoublev", (void **)&s->hdGetDoublev},
    {"hdSetDoublev", (void **)&s->hdSetDoublev},
    {"hdGetError", (void **)&s->hdGetError},
    {"hdCheckCalibration", (void **)&s->hdCheckCalibration},
    {"hdScheduleAsynchronous", (void **)&s->hdScheduleAsynchronous},
    {"hdUnschedule", (void **)&s->hdUnschedule},
    {"hdStartScheduler", (void **)&s->hdStartScheduler},
    {"hdStopScheduler", (void **)&s->hdStopScheduler},
  };
  for (size_t i = 0; i < sizeof fns / sizeof fns[0]; i++) {
    *fns[i].slot = dlsym(s->lib, fns[i].name);
    if (!*fns[i].slot) return (int)i + 1;
  }
  return 0;
}

void hs_close(HdServo *s) {
  if (s->lib) dlclose(s->lib);
  s->lib = NULL;
}

static void post(void *sem) { sem_post((sem_t *)sem); }

static void set_torque_mnm(HdServo *s, int d, const double tau_hd[3]) {
  s->hdMakeCurrentDevice(s->handle[d]);
  s->hdSetDoublev(HD_CURRENT_JOINT_TORQUE, tau_hd);
}

static void zero_all(HdServo *s) {
  static const double zero[3] = {0.0, 0.0, 0.0};
  for (int d = 0; d < s->ndev; d++) set_torque_mnm(s, d, zero);
}

static void force_all(HdServo *s, int on) {
  for (int d = 0; d < s->ndev; d++) {
    s->hdMakeCurrentDevice(s->handle[d]);
    if (on) {
      s->hdEnable(HD_FORCE_OUTPUT);
    } else {
      s->hdDisable(HD_FORCE_OUTPUT);
    }
  }
}

/* Session._last_tick: zero torque and force off on every device (inside the frames). */
static int last_tick(HdServo *s, int status) {
  zero_all(s);
  force_all(s, 0);
  s->status = status;
  return 0;
}

/* TouchDevice.send_action: clip in our joints, scale (the ramp-in), map to mN m, clip per
   motor, send; what was applied, mapped back to our joints, into applied. */
static void send(HdServo *s, int d, const double tau_nm[3], double scale, double applied[3]) {
  double tau[3], hd[3];
  for (int q = 0; q < 3; q++) {
    tau[q] = clip(tau_nm[q], s->torque_limit[q]) * scale;
  }
  for (int i = 0; i < 3; i++) {
    const double x = (s->torque_map[i][0] * tau[0] + s->torque_map[i][1] * tau[1]) + s->torque_map[i][2] * tau[2];
    hd[i] = clip(1000.0 * x, s->device_limit_mnm);
  }
  set_torque_mnm(s, d, hd);
  for (int i = 0; i < 3; i++) {
    applied[i] = (s->torque_back[i][0] * (hd[0] / 1000.0) + s->torque_back[i][1] * (hd[1] / 1000.0)) +
                 s->torque_back[i][2] * (hd[2] / 1000.0);
  }
}

/* The end of priming (Session._go): the checks, then the estimator reset and force on. */
static int go(HdServo *s, double theta_in[2][3]) {
  for (int d = 0; d < s->ndev; d++) {
    s->hdMakeCurrentDevice(s->handle[d]);
    s->calib[d] = s->hdCheckCalibration();
  }
  for (int d = 0; d < s->ndev; d++)
    if (s->calib[d] != HD_CALIBRATION_OK) {
      s->problem_dev = d;
      return last_tick(s, HS_UNCALIBRATED);
    }
  if (s->motion > s->rest_tol) return last_tick(s, HS_MOVING);
  double tau_dis[6];
  est_reset(&s->law, s->ndev, &theta_in[0][0], &s->omega[0][0], &s->tau_res[0][0], &s->theta_prev[0][0],
            &s->lpf_y[0][0], tau_dis);
  memcpy(s->theta, theta_in, sizeof s->theta);
  memcpy(s->applied, tau_dis, (size_t)s->ndev * 3 * sizeof(double)); /* tau_rest */
  memset(s->wds, 0, sizeof s->wds);
  for (int d = 0; d < 2; d++) s->wds[d].stop_step = -1;
  for (int i = 0; i < 9; i++) s->cmd[i] = i < 3 ? theta_in[0][i] : 0.0; /* follow: rest at the start pose */
  handoff_init(&s->ho, s->cmd);
  memcpy(s->theta0, theta_in, sizeof s->theta0); /* from now on: the pose the estimator started at */
  force_all(s, 1); /* only now that the controller is primed */
  return 1;
}

/* One controlled tick j: the law, the watchdog, the torques sent, the record. */
static void control(HdServo *s, int64_t j, double theta_in[2][3], double scale) {
  const int R = s->ndev;
  double tau_dis[2][3], tau_ref[2][3], tau_motor[2][3], safe[2][3];
  const double *check = NULL;
  if (s->follow) {
    RtShared *sh = s->sh;
    if (__atomic_load_n(&sh->policy_failed, __ATOMIC_ACQUIRE) && !s->wds[0].stopped) {
      s->wds[0].stopped = 1; /* reason WD_NONE: Python words it ("policy raised ...") */
      s->wds[0].stop_step = j;
    }
    check = handoff_tick(sh, &s->ho, j, s->theta[0], s->omega[0], s->tau_res[0], post);
    hold_command(s->linear, s->lpf_per_ms, s->lpf_k, s->ho.xp, s->ho.xn, (int)(j - s->ho.k0), sh->period,
                 sh->delta, j == 0, s->cmd);
  }
  for (int r = 0; r < R; r++)
    est_update(&s->law, theta_in[r], s->applied[r], s->theta[r], s->omega[r], s->theta_prev[r], s->lpf_y[r],
               tau_dis[r]);
  est_rfob(&s->law, R, &s->theta[0][0], &s->omega[0][0], &tau_dis[0][0], &s->tau_res[0][0]);
  if (s->follow) {
    law_follow(&s->law, s->cmd, s->theta[0], s->omega[0], s->tau_res[0], tau_dis[0], tau_ref[0], tau_motor[0]);
  } else {
    law_4ch(&s->law, (const double(*)[3])s->theta, (const double(*)[3])s->omega, (const double(*)[3])s->tau_res,
            (const double(*)[3])tau_dis, tau_ref, tau_motor);
  }
  for (int r = 0; r < R; r++) {
    wd_check(&s->wd, &s->wds[r], j, s->theta[r], s->omega[r], tau_motor[r], s->follow ? s->cmd : NULL, check,
             s->follow && s->sh ? s->sh->npred : 0);
    wd_safe(&s->wd, &s->wds[r], s->omega[r], tau_motor[r], safe[r]);
  }
  for (int r = 0; r < R; r++) send(s, r, safe[r], scale, s->applied[r]);
  /* the record: the slave is the last robot, the master (teleop) the first */
  const int sl = R - 1;
  for (int q = 0; q < 3; q++) {
    s->obs[9 * j + q] = s->theta[sl][q];
    s->obs[9 * j + 3 + q] = s->omega[sl][q];
    s->obs[9 * j + 6 + q] = s->tau_res[sl][q];
    if (!s->follow) {
      s->act[9 * j + q] = s->theta[0][q];
      s->act[9 * j + 3 + q] = s->omega[0][q];
      s->act[9 * j + 6 + q] = s->tau_res[0][q];
    }
    for (int r = 0; r < R; r++) {
      s->ref[(j * R + r) * 3 + q] = tau_ref[r][q];
      s->mot[(j * R + r) * 3 + q] = s->applied[r][q];
      s->dis[(j * R + r) * 3 + q] = tau_dis[r][q];
    }
  }
  if (s->follow)
    for (int i = 0; i < 9; i++) s->cmd_rec[9 * j + i] = s->cmd[i];
}

/* One tick inside the frames (Session.tick); 0 when it was the last. */
static int tick(HdServo *s, int64_t k) {
  if (__atomic_load_n(&s->stop_request, __ATOMIC_ACQUIRE)) return last_tick(s, HS_STOPPED);
  double theta_in[2][3], q_hd[3];
  for (int d = 0; d < s->ndev; d++) {
    s->hdMakeCurrentDevice(s->handle[d]);
    s->hdGetDoublev(HD_CURRENT_JOINT_ANGLES, q_hd);
    for (int i = 0; i < 3; i++)
      theta_in[d][i] = (s->joint_map[i][0] * q_hd[0] + s->joint_map[i][1] * q_hd[1]) + s->joint_map[i][2] * q_hd[2];
  }
  if (k < s->prime_ticks) {
    zero_all(s);
    if (k == 0) memcpy(s->theta0, theta_in, sizeof s->theta0);
    for (int d = 0; d < s->ndev; d++)
      for (int q = 0; q < 3; q++) {
        const double m = fabs(theta_in[d][q] - s->theta0[d][q]);
        if (m > s->motion) s->motion = m;
      }
    return k == s->prime_ticks - 1 ? go(s, theta_in) : 1;
  }
  const int64_t j = s->j;
  if (j >= s->steps || (s->stop_at >= 0 && j >= s->stop_at)) return last_tick(s, HS_COMPLETED);
  const double scale = s->ramp_ticks == 0 ? 1.0 : fmin(1.0, (double)(j + 1) / (double)s->ramp_ticks);
  control(s, j, theta_in, scale);
  __atomic_store_n(&s->j, j + 1, __ATOMIC_RELEASE);
  int stopped = 0;
  for (int r = 0; r < s->ndev; r++) stopped |= s->wds[r].stopped;
  if (s->stop_at < 0 && stopped) s->stop_at = j + 1 + s->hold_ticks;
  return 1;
}

/* A device stopped answering: zero torque and force off on every device, the error kept. */
static void abort_all(HdServo *s, HDErrorInfo err) {
  s->err_code = err.errorCode;
  s->err_internal = err.internalErrorCode;
  s->status = HS_DEVICE_ERROR;
  for (int d = 0; d < s->ndev; d++) s->hdBeginFrame(s->handle[d]);
  zero_all(s);
  for (int d = 0; d < s->ndev; d++) s->hdEndFrame(s->handle[d]);
  force_all(s, 0);
  for (int i = 0; i < 64 && s->hdGetError().errorCode != HD_SUCCESS; i++) {
  } /* what the dead device said since */
}

/* The HD servo callback (HDSchedulerCallback): one tick per call. */
unsigned int hs_callback(void *arg) {
  HdServo *s = (HdServo *)arg;
  if (__atomic_load_n(&s->done, __ATOMIC_ACQUIRE)) return HD_CALLBACK_DONE;
  const int64_t k = s->k;
  if (k < s->nstart) s->start_ns[k] = now_ns();
  for (int d = 0; d < s->ndev; d++) s->hdBeginFrame(s->handle[d]);
  const int go_on = tick(s, k);
  for (int d = 0; d < s->ndev; d++) s->hdEndFrame(s->handle[d]);
  __atomic_store_n(&s->k, k + 1, __ATOMIC_RELEASE);
  const HDErrorInfo err = s->hdGetError(); /* any HD call of this tick that failed */
  if (err.errorCode != HD_SUCCESS) {
    abort_all(s, err);
  } else if (go_on) {
    return HD_CALLBACK_CONTINUE;
  }
  __atomic_store_n(&s->done, 1, __ATOMIC_RELEASE);
  return HD_CALLBACK_DONE;
}

/* Schedule the callback at the highest priority and start the scheduler; the first HD error
   code (0: none). */
unsigned int hs_start(HdServo *s) {
  s->k = s->j = 0;
  s->stop_at = -1;
  s->status = HS_RUNNING;
  s->sched = s->hdScheduleAsynchronous(hs_callback, s, HD_MAX_SCHEDULER_PRIORITY);
  HDErrorInfo e = s->hdGetError();
  if (e.errorCode != HD_SUCCESS) return e.errorCode;
  s->hdStartScheduler();
  e = s->hdGetError();
  return e.errorCode;
}

/* Stop the scheduler and unschedule the callback (from the main thread, after the end). */
void hs_stop(HdServo *s) {
  s->hdStopScheduler();
  s->hdUnschedule(s->sched);
  __atomic_store_n(&s->done, 1, __ATOMIC_RELEASE);
}

/* Force off on every device from outside the servo loop (a stalled loop: the main thread). */
void hs_force_off(HdServo *s) { force_all(s, 0); }

/* The name of session status `code` (HS_*), NULL past the last one. */
const char *hs_status_name(int code) {
#define HS_NAME(n) #n,
  static const char *names[] = {HS_CODES(HS_NAME)};
  return code >= 0 && code < HS_COUNT ? names[code] : NULL;
}
