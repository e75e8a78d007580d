/* The HD servo shim's state (servo_hd.c): one session on real Touch devices (or the test
   stand-in), configured and read by runtime/hdservo.py through a ctypes mirror checked field
   by field (servo_layout.c). */

#ifndef BIL_SERVO_HD_H
#define BIL_SERVO_HD_H

#include <stdint.h>

#include "servo_handoff.h"
#include "servo_law.h"

/* How a session ended (runtime/hdservo.py HsStatus has the same names, checked at load). */
#define HS_CODES(X) X(RUNNING) X(COMPLETED) X(STOPPED) X(UNCALIBRATED) X(MOVING) X(DEVICE_ERROR)
#define HS_ENUM(n) HS_##n,
enum { HS_CODES(HS_ENUM) HS_COUNT };

typedef unsigned int HHD;
typedef struct {
  unsigned int errorCode;
  int internalErrorCode;
  HHD hHD;
} HDErrorInfo;

typedef struct {
  /* the HD API, resolved at run time from the library HDLibrary loaded (hs_open) */
  void *lib;
  void (*hdBeginFrame)(HHD);
  void (*hdEndFrame)(HHD);
  void (*hdMakeCurrentDevice)(HHD);
  void (*hdEnable)(unsigned int);
  void (*hdDisable)(unsigned int);
  void (*hdGetDoublev)(unsigned int, double *);
  void (*hdSetDoublev)(unsigned int, const double *);
  HDErrorInfo (*hdGetError)(void);
  unsigned int (*hdCheckCalibration)(void);
  unsigned long (*hdScheduleAsynchronous)(unsigned int (*)(void *), void *, unsigned short);
  void (*hdUnschedule)(unsigned long);
  void (*hdStartScheduler)(void);
  void (*hdStopScheduler)(void);
  /* configuration: ndev 2 (teleop: master, slave; the 4ch law) or 1 (follow: the slave, the
     command follower and the policy handoff sh) */
  int32_t ndev, follow;
  HHD handle[2];
  Law law;
  WdConfig wd;
  int32_t linear, lpf_per_ms;
  double lpf_k;
  double joint_map[3][3];   /* θ = A q */
  double torque_map[3][3];  /* τ_hd = Aᵀ τ */
  double torque_back[3][3]; /* A⁻ᵀ: what was applied, in our joints */
  double torque_limit[3];   /* N m, our joints */
  double device_limit_mnm;  /* per motor, HD units */
  int64_t prime_ticks, ramp_ticks, hold_ticks, steps, nstart;
  double rest_tol;
  RtShared *sh;
  /* records, preallocated: (steps, 9), (steps, 9), (steps, 9), (steps, ndev, 3) x 3 */
  double *obs, *act, *cmd_rec, *ref, *mot, *dis;
  int64_t *start_ns; /* (nstart) start of every call, priming and the last one included */
  /* Python -> C */
  int32_t stop_request;
  /* state */
  int32_t done, status, problem_dev;
  uint32_t err_code;
  int32_t err_internal;
  uint32_t calib[2];
  int64_t k, j, stop_at;
  unsigned long sched;
  double motion, theta0[2][3]; /* the first reading; after priming the estimator's start pose */
  double theta[2][3], omega[2][3], tau_res[2][3], theta_prev[2][3], lpf_y[2][3], applied[2][3];
  double cmd[9];
  WdState wds[2];
  Handoff ho;
} HdServo;

#endif
