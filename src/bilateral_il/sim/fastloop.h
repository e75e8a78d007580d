/* The jobs Python fills for the compiled loops (fastloop.c, servo_rt.c), and the one tick of
   autonomous execution they share. Every struct here has its layout exported (servo_layout.c)
   and checked field by field against its ctypes mirror at load. */

#ifndef BIL_FASTLOOP_H
#define BIL_FASTLOOP_H

#include <stddef.h>
#include <stdint.h>

#include <mujoco/mujoco.h>

#include "servo_law.h"

/* The leading fields FlJob and FrJob share (fastloop.JOB_HEADER mirrors them, in order): the
 * controller's constants and numpy's loops (Law); the model and per-env data; the world's
 * layout (role 0 master, 1 slave); the simulator's true properties. */
#define JOB_HEADER                                                         \
  Law law;                                                                 \
  const mjModel *m;                                                        \
  mjData **d;                                                              \
  int nenv, nsteps, substeps, pyramidal;                                   \
  int qadr[2][3], vadr[2][3], act[2][3];                                   \
  int tip_site[2], paper_mocap;                                            \
  double base_offset[2][3];                                                \
  double quantum, sim_coulomb[2][3], coulomb_smoothing, sim_limit[3];

/* The fields every job starts with, as a struct of its own: the world helpers take it (FlJob
   and FrJob both begin with JOB_HEADER, so a job's address is a JobHeader's). */
typedef struct {
  JOB_HEADER
} JobHeader;

typedef struct {
  JOB_HEADER
  /* kinematics */
  double l1, l2;
  /* operator: config scalars */
  double dt, hand_k, hand_d, force_gain, descend_speed, settle_s;
  /* a radial sweep of the swing's radius (a task's operator: the wipe's; sweep_m 0: none) */
  double sweep_m, sweep_period;
  /* operator: per env (nenv,) or (nenv, 3) */
  const double *period, *amplitude, *center, *press, *radius, *z_int0, *tremor_m;
  const double *two_pi_hz;    /* (nenv,) 2π·tremor frequency */
  const double *tremor_phase; /* (nenv, 3) */
  const int64_t *delay_steps;
  /* inputs */
  const double *theta0;    /* (nenv, 3) controller start */
  const double *lpf_y0;    /* (nenv, 2, 3) DOB low-pass state after reset */
  const double *tau_rest;  /* (nenv, 2, 3) motor torque at rest after reset */
  const double *noise;     /* (nenv, nsteps, 2, 3) encoder noise */
  int nev;
  const int64_t *ev_step;  /* (nev,) control step of each paper-height change */
  const double *ev_height; /* (nev, nenv) */
  /* outputs, env-major (nenv, nsteps, k) */
  double *obs, *act_rec, *ref_m, *ref_s, *mot_m, *mot_s, *dis_m, *dis_s;
  double *th_m, *th_s, *hand, *paper, *contact, *pen_tip, *height, *stylus_tip;
  double *contact_time; /* (nenv,) NaN if never */
  double *felt;         /* (nenv, maxdepth) scratch ring buffers */
  int maxdepth;
  /* the watchdog (the real-time thread's, as the Python session's teleop step; the batch
     loop has none: wd_state NULL) and its damped hold before the end */
  WdState *wd_state; /* (nenv, 2): master, slave */
  WdConfig wd;
  int64_t wd_hold_ticks;
} FlJob;

/* One env of teleoperation between ticks (C only): the controller's state (rows 0 master,
   1 slave), the operator's hand force and phase, the master's Jacobian, the paper's events. */
typedef struct {
  double theta[2][3], omega[2][3], tau_res[2][3], theta_prev[2][3], lpf_y[2][3], applied[2][3];
  double hand_force[3], jac[3][3];
  int jac_valid, ring_k, phase, drawing, ramped, ev;
  double z_int, draw_start, op_t, cur_height;
} FlEnv;

/* One env of autonomous execution: the slave's estimator, the torque applied over the last
   period, the command of the last frame, its watchdog, the paper's height events. */
typedef struct {
  double theta[3], omega[3], tau_res[3], theta_prev[3], lpf_y[3];
  double applied[3]; /* slave torque applied over the last period */
  double cmd[9];
  WdState wd;
  int ev;
  double cur_height;
} FrEnv;

typedef struct {
  JOB_HEADER
  /* command hold and 1 ms LPF (lpf_per_ms: 0 off, 1 on, 2 on with the hold's lead; kernel.lpf_mode) */
  int linear, lpf_per_ms;
  double lpf_k;
  WdConfig wd;
  /* this segment: steps k0 .. k0 + nseg - 1; the new command (x_next) and its prediction
     arrive at step k0 + delta (the policy latency); before it the command stays x_prev */
  int k0, nseg, npred, delta;
  const double *x_prev, *x_next; /* (nenv, 9) */
  const double *pred;            /* (nenv, npred), checked at step k0 when npred > 0 */
  const double *noise;           /* (nenv, nsteps, 2, 3) */
  int nev;
  const int64_t *ev_step;
  const double *ev_height; /* (nev, nenv) */
  FrEnv *env;
  /* outputs (nenv, nsteps, k) */
  double *obs, *cmd_rec, *ref, *mot, *dis, *th, *paper, *contact, *pen_tip, *height;
} FrJob;

/* What one tick needs from the policy side: the commands the hold moves between (for frames
   k0 - 1 and k0 + period - 1), the tick's phase k - k0 in the policy step, and the prediction
   the watchdog checks at this tick (pred != NULL: the tick it reached the command). */
typedef struct {
  const double *xp, *xn;
  int phase, period, delta;
  const double *pred;
  int npred;
} FrHold;

/* One 1 ms tick of teleoperation env e at frame k, and its start (fastloop.c). */
void fl_begin(const FlJob *j, int e, FlEnv *st);
void fl_tick(const FlJob *j, int e, int k, FlEnv *st);

/* One 1 ms tick of autonomous env e at frame k (fastloop.c). */
void fr_tick(const FrJob *j, int e, int k, const FrHold *h);

#endif
