/* The 1 kHz control law, once: estimator (pseudo-derivative, DOB, RFOB), the 4ch bilateral
   law, the command follower, the watchdog and the command hold with its 1 ms LPF.

   Every caller of the law uses these functions: the batch teleop loop (run_env) and the
   autonomous tick (fr_tick) in fastloop.c, the real-time thread (servo_rt.c) and the HD servo
   callback for real Touch devices (servo_hd.c). Each is the Python reference path
   (control/bilateral.py, observers.py, filters.py, execution/watchdog.py, execution/kernel.py)
   operation for operation, so that records are equal bit for bit: every transcendental goes
   through numpy's own ufunc inner loop, called on as many elements as numpy's call has
   (numpy's SIMD loops may round a lone element differently from a pair), the code is
   compiled without FMA contraction, and sums keep numpy's order. */

#ifndef BIL_SERVO_LAW_H
#define BIL_SERVO_LAW_H

#include <math.h>
#include <stdint.h>

typedef void (*ufunc_loop)(char **args, const intptr_t *dims, const intptr_t *steps, void *data);

/* The controller's constants (control/bilateral.py, observers.py, filters.py) and numpy's
   inner loops (double -> double) with their data pointers. */
typedef struct {
  ufunc_loop f_tanh, f_sin, f_cos;
  void *d_tanh, *d_sin, *d_cos;
  double pd_a, pd_g, lp_a, lp_b, j_n_g[3], grav_a, grav_b, nom_coulomb[3], viscous[3], omega_s;
  double half_jkp[3], half_jkd[3], half_kf, ctrl_limit[3];
} Law;

/* Watchdog stop codes, in the order of execution/watchdog.py StopCode (checked by name at load). */
#define WD_CODES(X) X(NONE) X(COMMAND) X(PREDICTION) X(STATE) X(TORQUE) X(OVER) X(UNDER) X(SATURATION)
#define WD_ENUM(n) WD_##n,
enum { WD_CODES(WD_ENUM) WD_COUNT };

/* The watchdog's limits (execution/watchdog.py WatchdogConfig): joint limits, the saturation
   level (fraction · torque limit) and duration, the damped hold's damping. */
typedef struct {
  double lo[3], hi[3], sat_level[3], damping;
  int64_t sat_steps;
} WdConfig;

/* One robot's watchdog state: saturation counters, and why and when it stopped. */
typedef struct {
  int64_t sat_count[3];
  int64_t stop_step;
  int stopped, reason, reason_joint;
  double reason_value;
} WdState;

static const intptr_t STEP8[2] = {8, 8};

static inline void npy1(ufunc_loop f, void *data, double *x, double *y, intptr_t n, intptr_t stride) {
  char *args[2] = {(char *)x, (char *)y};
  intptr_t steps[2] = {stride, stride};
  intptr_t dims[1] = {n};
  f(args, dims, steps, data);
}

static inline double npy_scalar(ufunc_loop f, void *data, double x) {
  double y;
  char *args[2] = {(char *)&x, (char *)&y};
  intptr_t dims[1] = {1};
  f(args, dims, STEP8, data);
  return y;
}

/* np.minimum / np.maximum semantics (NaN propagates) */
static inline double clip(double x, double lim) {
  if (x > lim) x = lim;
  if (x < -lim) x = -lim;
  return x;
}

static inline int all_finite(const double *x, int n) {
  for (int i = 0; i < n; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}

/* NominalModel.gravity for R robots (1 or 2, rows of 3) into g: τ_g1 = 0,
   τ_g2 = a cos θ2 + b cos(θ2 + θ3), τ_g3 = b cos(θ2 + θ3); column-wise numpy calls of R elements. */
static inline void est_gravity(const Law *L, int R, const double *theta, double *g) {
  double c23[2], c2[2];
  for (int r = 0; r < R; r++) {
    c23[r] = theta[3 * r + 1] + theta[3 * r + 2];
    c2[r] = theta[3 * r + 1];
  }
  npy1(L->f_cos, L->d_cos, c23, c23, R, 8);
  npy1(L->f_cos, L->d_cos, c2, c2, R, 8);
  for (int r = 0; r < R; r++) {
    g[3 * r] = 0.0;
    g[3 * r + 2] = c23[r] * L->grav_b;
    g[3 * r + 1] = c2[r] * L->grav_a;
    g[3 * r + 1] = g[3 * r + 1] + g[3 * r + 2];
  }
}

/* RobotEstimator.reset for R robots (rows of 3): at rest at theta, the DOB primed with the
   nominal gravity torque (which is also the motor torque at rest, tau_rest). */
static inline void est_reset(const Law *L, int R, const double *theta, double *omega, double *tau_res,
                             double *theta_prev, double *lpf_y, double *tau_dis) {
  est_gravity(L, R, theta, tau_dis);
  for (int r = 0; r < R; r++) {
    const double *g = tau_dis + 3 * r;
    for (int q = 0; q < 3; q++) {
      theta_prev[3 * r + q] = theta[3 * r + q];
      omega[3 * r + q] = 0.0;
      tau_res[3 * r + q] = 0.0;
      lpf_y[3 * r + q] = g[q] + L->j_n_g[q] * 0.0;
    }
  }
}

/* The pseudo-derivative and the DOB for one robot: the measured angles enc, the torque applied
   over the last period; theta, omega, theta_prev, lpf_y updated, tau_dis out (all (3,)). */
static inline void est_update(const Law *L, const double enc[3], const double applied[3], double theta[3],
                              double omega[3], double theta_prev[3], double lpf_y[3], double tau_dis[3]) {
  for (int q = 0; q < 3; q++) {
    const double tau_in = applied[q];
    theta[q] = enc[q];
    double dd = theta[q] - theta_prev[q];
    dd = dd * L->pd_g;
    omega[q] = omega[q] * L->pd_a;
    omega[q] = omega[q] + dd;
    theta_prev[q] = theta[q];
    const double jgw = omega[q] * L->j_n_g[q];
    const double u = tau_in + jgw;
    const double bu = u * L->lp_b;
    lpf_y[q] = lpf_y[q] * L->lp_a;
    lpf_y[q] = lpf_y[q] + bu;
    tau_dis[q] = lpf_y[q] - jgw;
  }
}

/* The RFOB for R robots (1 or 2, rows of 3): tau_res = tau_dis - gravity(theta) - friction(omega),
   friction in one numpy call of 3R elements. */
static inline void est_rfob(const Law *L, int R, const double *theta, const double *omega,
                            const double *tau_dis, double *tau_res) {
  double g[6], f[6];
  est_gravity(L, R, theta, g);
  for (int i = 0; i < 3 * R; i++) {
    tau_res[i] = tau_dis[i] - g[i];
    f[i] = omega[i] / L->omega_s;
  }
  npy1(L->f_tanh, L->d_tanh, f, f, 3 * R, 8);
  for (int i = 0; i < 3 * R; i++) {
    f[i] = f[i] * L->nom_coulomb[i % 3];
    f[i] = f[i] + L->viscous[i % 3] * omega[i];
    tau_res[i] = tau_res[i] - f[i];
  }
}

/* The 4ch bilateral law (DESIGN.md §3), rows 0 master, 1 slave:
   tau_ref_m = J_n/2 [Kp(θs − θm) + Kd(ωs − ωm)] − Kf/2 (τm + τs), tau_ref_s its mirror;
   motor torque = tau_ref + tau_dis, clipped to the controller's limit. */
static inline void law_4ch(const Law *L, const double theta[2][3], const double omega[2][3],
                           const double tau_res[2][3], const double tau_dis[2][3], double tau_ref[2][3],
                           double tau_motor[2][3]) {
  for (int q = 0; q < 3; q++) {
    double dth = theta[1][q] - theta[0][q];
    dth = dth * L->half_jkp[q];
    double dom = omega[1][q] - omega[0][q];
    dom = dom * L->half_jkd[q];
    const double pos = dth + dom;
    double force = tau_res[0][q] + tau_res[1][q];
    force = force * L->half_kf;
    tau_ref[0][q] = pos - force;
    tau_ref[1][q] = -pos;
    tau_ref[1][q] = tau_ref[1][q] - force;
    for (int r = 0; r < 2; r++) tau_motor[r][q] = clip(tau_ref[r][q] + tau_dis[r][q], L->ctrl_limit[q]);
  }
}

/* The slave following the command (θ_cmd, ω_cmd, τ_cmd) (paper eqs. 3–5, 12–14). */
static inline void law_follow(const Law *L, const double cmd[9], const double theta[3], const double omega[3],
                              const double tau_res[3], const double tau_dis[3], double tau_ref[3],
                              double tau_motor[3]) {
  for (int q = 0; q < 3; q++) {
    tau_ref[q] = L->half_jkp[q] * (cmd[q] - theta[q]) + L->half_jkd[q] * (cmd[3 + q] - omega[q]) -
                 L->half_kf * (cmd[6 + q] + tau_res[q]);
    tau_motor[q] = clip(tau_ref[q] + tau_dis[q], L->ctrl_limit[q]);
  }
}

/* This frame's command (PolicyKernel.frame_command): before δ the previous command xp; then the
   new one xn (or the linear ramp between them); then the 1 ms LPF (except at the first frame). */
static inline void hold_command(int linear, int lpf_per_ms, double lpf_k, const double xp[9], const double xn[9],
                                int phase, int period, int delta, int first, double cmd[9]) {
  double x_now[9];
  if (phase < delta) {
    for (int i = 0; i < 9; i++) x_now[i] = xp[i];
  } else if (linear && lpf_per_ms == 2) {
    /* the hold leads by the 1 ms LPF's delay on a ramp, K / (1 - K) frames (kernel.x_at) */
    const double lead = lpf_k / (1.0 - lpf_k);
    const double w_end = ((double)period + lead) / period, w_now = ((double)(phase + 1) + lead) / period;
    const double w = w_now < w_end ? w_now : w_end;
    for (int i = 0; i < 9; i++) x_now[i] = xp[i] + w * (xn[i] - xp[i]);
  } else if (linear) {
    const double w = (double)(phase + 1) / period; /* (phase + 1) / policy period */
    for (int i = 0; i < 9; i++) x_now[i] = xp[i] + w * (xn[i] - xp[i]);
  } else {
    for (int i = 0; i < 9; i++) x_now[i] = xn[i];
  }
  if (lpf_per_ms && !first) {
    for (int i = 0; i < 9; i++) cmd[i] = lpf_k * cmd[i] + (1.0 - lpf_k) * x_now[i];
  } else {
    for (int i = 0; i < 9; i++) cmd[i] = x_now[i];
  }
}

/* Watchdog.check for one robot at step k: saturation counted while running; the first failing
   check (command, prediction, state, torque, joint limits, sustained saturation) stops it.
   cmd and pred may be NULL (not checked). */
static inline void wd_check(const WdConfig *w, WdState *s, int64_t k, const double theta[3], const double omega[3],
                            const double tau_motor[3], const double *cmd, const double *pred, int npred) {
  const int running = !s->stopped;
  int sustained[3], over[3], under[3], bad = 0;
  for (int q = 0; q < 3; q++) {
    const int saturated = fabs(tau_motor[q]) >= w->sat_level[q];
    if (running) s->sat_count[q] = saturated ? s->sat_count[q] + 1 : 0;
    sustained[q] = s->sat_count[q] >= w->sat_steps;
    over[q] = theta[q] > w->hi[q];
    under[q] = theta[q] < w->lo[q];
    bad |= sustained[q] | over[q] | under[q];
  }
  const int cmd_ok = cmd == NULL || all_finite(cmd, 9);
  const int pred_ok = pred == NULL || npred <= 0 || all_finite(pred, npred);
  const int state_ok = all_finite(theta, 3) && all_finite(omega, 3);
  const int torque_ok = all_finite(tau_motor, 3);
  bad |= !cmd_ok | !pred_ok | !state_ok | !torque_ok;
  if (!(bad && running)) return;
  int reason = WD_NONE, joint = 0;
  double value = 0.0;
  if (!cmd_ok) {
    reason = WD_COMMAND;
  } else if (!pred_ok) {
    reason = WD_PREDICTION;
  } else if (!state_ok) {
    reason = WD_STATE;
  } else if (!torque_ok) {
    reason = WD_TORQUE;
  } else if (over[0] | under[0] | over[1] | under[1] | over[2] | under[2]) {
    for (joint = 0; !(over[joint] | under[joint]); joint++) {
    }
    reason = over[joint] ? WD_OVER : WD_UNDER;
    value = theta[joint];
  } else if (sustained[0] | sustained[1] | sustained[2]) {
    for (joint = 0; !sustained[joint]; joint++) {
    }
    reason = WD_SATURATION;
    value = (double)s->sat_count[joint];
  }
  if (reason != WD_NONE) {
    s->stopped = 1;
    s->stop_step = k;
    s->reason = reason;
    s->reason_joint = joint;
    s->reason_value = value;
  }
}

/* Watchdog.safe_torque for one robot: the motor torque, or the damped hold −D·ω once stopped. */
static inline void wd_safe(const WdConfig *w, const WdState *s, const double omega[3], const double tau_motor[3],
                           double out[3]) {
  for (int q = 0; q < 3; q++) {
    double hold = -w->damping * omega[q];
    if (!isfinite(hold)) hold = 0.0;
    out[q] = s->stopped ? hold : tau_motor[q];
  }
}

#endif
