/* The 1 kHz bilateral teleoperation loop in C (bilateral_il.sim.fastloop compiles and loads it).

   One call runs whole demonstrations: for every env, 13 000 control periods of encoder
   reading, pseudo-derivative, DOB/RFOB, 4ch law, virtual operator (default behaviour),
   friction and hand torques, mj_step substeps and recording, with no Python in between.
   Each env has its own mjData on one shared (read-only) single-env mjModel, so an env's
   trajectory never depends on the others (no shared constraint solve) and the envs of a
   call can run on several threads; fl_run_envs(first, count) is called from Python
   threads over blocks of envs (ctypes releases the GIL).

   It is the same computation as the Python reference path (teleop/loop.py with a
   single-env TouchWorld, control/*.py, operator/virtual_operator.py), operation for
   operation, so records are equal bit for bit: every transcendental goes through numpy's
   own ufunc inner loop (numpy's tanh differs from libm's in the last bit), the code is
   compiled without FMA contraction, and sums keep numpy's order. tests/sim/test_fastloop.py
   pins that equality. Keep the two in step when either changes. */

#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <semaphore.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <mujoco/mujoco.h>

typedef void (*ufunc_loop)(char **args, const intptr_t *dims, const intptr_t *steps, void *data);

/* The leading fields FlJob and FrJob share (fastloop.JOB_HEADER mirrors them, in order):
 * numpy's inner loops (double -> double) and their data pointers; the model and per-env data;
 * the world's layout (role 0 master, 1 slave); the simulator's true properties; the
 * controller's constants. */
#define JOB_HEADER                                                                              \
  ufunc_loop f_tanh, f_sin, f_cos;                                                              \
  void *d_tanh, *d_sin, *d_cos;                                                                 \
  const mjModel *m;                                                                             \
  mjData **d;                                                                                   \
  int nenv, nsteps, substeps, pyramidal;                                                        \
  int qadr[2][3], vadr[2][3], act[2][3];                                                        \
  int tip_site[2], paper_mocap;                                                                 \
  double base_offset[2][3];                                                                     \
  double quantum, sim_coulomb[2][3], coulomb_smoothing, sim_limit[3];                           \
  double pd_a, pd_g, lp_a, lp_b, j_n_g[3], grav_a, grav_b, nom_coulomb[3], viscous[3], omega_s; \
  double half_jkp[3], half_jkd[3], half_kf, ctrl_limit[3];

typedef struct {
  JOB_HEADER
  /* kinematics */
  double l1, l2;
  /* operator: config scalars */
  double dt, hand_k, hand_d, force_gain, descend_speed, settle_s;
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
} FlJob;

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

/* The fields every job starts with, as a struct of its own: the shared helpers below take it
   (FlJob and FrJob both begin with JOB_HEADER, so a job's address is a JobHeader's). */
typedef struct {
  JOB_HEADER
} JobHeader;

/* world.read_encoders for one joint: the true angle plus noise, quantised to the counts */
static inline double encoder(const JobHeader *h, double angle, double noise) {
  double x = angle + noise;
  x = x / h->quantum;
  x = rint(x);
  return x * h->quantum;
}

/* the pen's contact force: pyramidal cone, 4 edges sum to the normal force; elliptic: row 0 */
static double contact_normal_force(const JobHeader *h, const mjData *d) {
  double cf = 0.0;
  for (int c = 0; c < d->ncon; c++) {
    const double *ef = d->efc_force + d->contact[c].efc_address;
    cf += h->pyramidal ? ef[0] + ef[1] + ef[2] + ef[3] : ef[0];
  }
  return cf;
}

/* world.step's smoothed Coulomb friction of both devices, -c·tanh(ω/s), into qfrc (2, 3) */
static void coulomb_torque(const JobHeader *h, const mjData *d, double qfrc[2][3]) {
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) qfrc[r][q] = d->qvel[h->vadr[r][q]] / h->coulomb_smoothing;
  npy1(h->f_tanh, h->d_tanh, &qfrc[0][0], &qfrc[0][0], 6, 8);
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) qfrc[r][q] = qfrc[r][q] * -h->sim_coulomb[r][q];
}

/* kinematics.jacobian for one master angle vector */
static void jacobian(const FlJob *j, const double th[3], double jac[3][3]) {
  double t23 = th[1] + th[2];
  double l1c2 = j->l1 * npy_scalar(j->f_cos, j->d_cos, th[1]);
  double l2c23 = j->l2 * npy_scalar(j->f_cos, j->d_cos, t23);
  double drho3 = -j->l2 * npy_scalar(j->f_sin, j->d_sin, t23);
  double drho2 = -j->l1 * npy_scalar(j->f_sin, j->d_sin, th[1]) + drho3;
  double rho = l1c2 + l2c23;
  double c1 = npy_scalar(j->f_cos, j->d_cos, th[0]), s1 = npy_scalar(j->f_sin, j->d_sin, th[0]);
  jac[0][0] = -rho * s1;
  jac[0][1] = drho2 * c1;
  jac[0][2] = drho3 * c1;
  jac[1][0] = rho * c1;
  jac[1][1] = drho2 * s1;
  jac[1][2] = drho3 * s1;
  jac[2][0] = 0.0;
  jac[2][1] = rho;
  jac[2][2] = l2c23;
}

static void run_env(const FlJob *j, int e) {
  const mjModel *m = j->m;
  mjData *d = j->d[e];
  const int T = j->nsteps;
  /* controller state: rows 0 master, 1 slave */
  double theta[2][3], omega[2][3], tau_res[2][3], theta_prev[2][3], lpf_y[2][3], tau_dis[2][3];
  double tau_ref[2][3], tau_motor[2][3], tau_in[2][3], applied[2][3];
  double tmp[2][3], jgw[2][3], g[2][3], f[2][3];
  double hand_force[3] = {0.0, 0.0, 0.0}, jac[3][3];
  int jac_valid = 0;
  /* operator */
  const int delay = (int)j->delay_steps[e];
  const int depth = delay + 1;
  double *felt = j->felt + (size_t)e * j->maxdepth;
  int ring_k = 0, phase = 0, drawing = 0, ramped = 0; /* 0 DESCEND, 1 SETTLE, 2 DRAW */
  double z_int = j->z_int0[e], draw_start = INFINITY, op_t = 0.0;
  const double period = j->period[e], amplitude = j->amplitude[e], center = j->center[e];
  const double press = j->press[e], radius = j->radius[e], tremor_m = j->tremor_m[e];
  const double two_pi_hz = j->two_pi_hz[e], *tremor_phase = j->tremor_phase + 3 * e;
  int ev = 0;
  double cur_height = d->mocap_pos[3 * j->paper_mocap + 2];
  j->contact_time[e] = NAN;
  for (int i = 0; i < depth; i++) felt[i] = 0.0;
  /* ctrl.reset: estimator at theta0, DOB primed with the nominal gravity; tau_applied = tau_rest */
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) {
      theta[r][q] = j->theta0[3 * e + q];
      theta_prev[r][q] = theta[r][q];
      omega[r][q] = 0.0;
      tau_res[r][q] = 0.0;
      applied[r][q] = j->tau_rest[6 * e + 3 * r + q];
    }
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) lpf_y[r][q] = j->lpf_y0[6 * e + 3 * r + q];
  const double *noise = j->noise + (size_t)e * T * 6;
  for (int k = 0; k < T; k++) {
    if (ev < j->nev && j->ev_step[ev] == k) {
      cur_height = j->ev_height[(size_t)ev * j->nenv + e];
      d->mocap_pos[3 * j->paper_mocap + 2] = cur_height;
      ev++;
    }
    /* world.read_encoders */
    double enc[2][3];
    for (int r = 0; r < 2; r++)
      for (int q = 0; q < 3; q++) {
        enc[r][q] = encoder((const JobHeader *)j, d->qpos[j->qadr[r][q]], noise[(size_t)k * 6 + 3 * r + q]);
      }
    /* ctrl.advance: estimator.update */
    for (int r = 0; r < 2; r++)
      for (int q = 0; q < 3; q++) {
        tau_in[r][q] = applied[r][q];
        theta[r][q] = enc[r][q];
        /* pseudo-derivative */
        double dd = theta[r][q] - theta_prev[r][q];
        dd = dd * j->pd_g;
        omega[r][q] = omega[r][q] * j->pd_a;
        omega[r][q] = omega[r][q] + dd;
        theta_prev[r][q] = theta[r][q];
        /* DOB */
        jgw[r][q] = omega[r][q] * j->j_n_g[q];
        double u = tau_in[r][q] + jgw[r][q];
        double bu = u * j->lp_b;
        lpf_y[r][q] = lpf_y[r][q] * j->lp_a;
        lpf_y[r][q] = lpf_y[r][q] + bu;
        tau_dis[r][q] = lpf_y[r][q] - jgw[r][q];
      }
    /* RFOB: nominal gravity (column-wise numpy calls) and friction (one call on (2, 3)) */
    {
      double c23[2] = {theta[0][1] + theta[0][2], theta[1][1] + theta[1][2]};
      double c2[2] = {theta[0][1], theta[1][1]};
      npy1(j->f_cos, j->d_cos, c23, c23, 2, 8);
      npy1(j->f_cos, j->d_cos, c2, c2, 2, 8);
      for (int r = 0; r < 2; r++) {
        g[r][0] = 0.0;
        g[r][2] = c23[r] * j->grav_b;
        g[r][1] = c2[r] * j->grav_a;
        g[r][1] = g[r][1] + g[r][2];
      }
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) {
          tau_res[r][q] = tau_dis[r][q] - g[r][q];
          f[r][q] = omega[r][q] / j->omega_s;
        }
      npy1(j->f_tanh, j->d_tanh, &f[0][0], &f[0][0], 6, 8);
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) {
          f[r][q] = f[r][q] * j->nom_coulomb[q];
          f[r][q] = f[r][q] + j->viscous[q] * omega[r][q];
          tau_res[r][q] = tau_res[r][q] - f[r][q];
        }
    }
    /* 4ch law */
    for (int q = 0; q < 3; q++) {
      double dth = theta[1][q] - theta[0][q];
      dth = dth * j->half_jkp[q];
      double dom = omega[1][q] - omega[0][q];
      dom = dom * j->half_jkd[q];
      double pos = dth + dom;
      double force = tau_res[0][q] + tau_res[1][q];
      force = force * j->half_kf;
      tau_ref[0][q] = pos - force;
      tau_ref[1][q] = -pos;
      tau_ref[1][q] = tau_ref[1][q] - force;
      for (int r = 0; r < 2; r++) tau_motor[r][q] = clip(tau_ref[r][q] + tau_dis[r][q], j->ctrl_limit[q]);
    }
    /* recording (teleop/loop.py) */
    const size_t o3 = ((size_t)e * T + k) * 3, o9 = ((size_t)e * T + k) * 9, o1 = (size_t)e * T + k;
    for (int q = 0; q < 3; q++) {
      j->act_rec[o9 + q] = theta[0][q];
      j->act_rec[o9 + 3 + q] = omega[0][q];
      j->act_rec[o9 + 6 + q] = tau_res[0][q];
      j->obs[o9 + q] = theta[1][q];
      j->obs[o9 + 3 + q] = omega[1][q];
      j->obs[o9 + 6 + q] = tau_res[1][q];
      j->ref_m[o3 + q] = tau_ref[0][q];
      j->ref_s[o3 + q] = tau_ref[1][q];
      j->dis_m[o3 + q] = tau_dis[0][q];
      j->dis_s[o3 + q] = tau_dis[1][q];
      j->th_m[o3 + q] = d->qpos[j->qadr[0][q]];
      j->th_s[o3 + q] = d->qpos[j->qadr[1][q]];
    }
    double tips[2][3];
    for (int r = 0; r < 2; r++)
      for (int q = 0; q < 3; q++) tips[r][q] = d->site_xpos[3 * j->tip_site[r] + q] - j->base_offset[r][q];
    for (int q = 0; q < 3; q++) {
      j->stylus_tip[o3 + q] = tips[0][q];
      j->pen_tip[o3 + q] = tips[1][q];
    }
    if (!jac_valid) {
      double thm[3] = {d->qpos[j->qadr[0][0]], d->qpos[j->qadr[0][1]], d->qpos[j->qadr[0][2]]};
      jacobian(j, thm, jac);
      jac_valid = 1;
    }
    for (int q = 0; q < 3; q++) { /* -einsum("bij,bi->bj", J, F) */
      double s = (jac[0][q] * hand_force[0] + jac[1][q] * hand_force[1]) + jac[2][q] * hand_force[2];
      j->hand[o3 + q] = -s;
      j->paper[o3 + q] = -d->qfrc_constraint[j->vadr[1][q]]; /* loop.py negates at the end */
    }
    j->contact[o1] = contact_normal_force((const JobHeader *)j, d);
    j->height[o1] = cur_height;
    /* virtual operator: hand_force(tips[0], master_tip_velocity(), tips[1]) */
    double vel[3];
    for (int i = 0; i < 3; i++) { /* einsum("bij,bj->bi", J, v_m): numpy pairs terms 0 and 2 first */
      vel[i] = (jac[i][0] * d->qvel[j->vadr[0][0]] + jac[i][2] * d->qvel[j->vadr[0][2]]) +
               jac[i][1] * d->qvel[j->vadr[0][1]];
    }
    {
      const double ot = op_t;
      const double delayed = felt[((ring_k - delay) % depth + depth) % depth];
      const double press_error = -delayed - press;
      const double rise = j->force_gain * press_error * j->dt;
      if (drawing) {
        z_int += rise;
      } else {
        int descend = phase == 0;
        if (descend && (-delayed > 0.5 * press)) {
          j->contact_time[e] = ot;
          draw_start = ot + j->settle_s;
          phase = 1;
        }
        if (phase == 1 && ot >= draw_start) phase = 2;
        descend = phase == 0;
        z_int = descend ? z_int - j->descend_speed * j->dt : z_int + rise;
        drawing = phase == 2;
      }
      double tau = ot - draw_start;
      if (!(tau >= 0.0)) tau = (tau != tau) ? tau : 0.0; /* np.maximum(x, 0.0) */
      double amp;
      if (ramped) {
        amp = amplitude;
      } else {
        double ramp = tau / period;
        if (ramp > 1.0) ramp = 1.0;
        ramp = ramp * ramp * (3 - 2 * ramp);
        amp = ramp * amplitude;
        ramped = drawing && ramp == 1.0;
      }
      double phi = center + amp * npy_scalar(j->f_sin, j->d_sin, 2 * M_PI * tau / period);
      double p_int[3];
      p_int[0] = radius * npy_scalar(j->f_cos, j->d_cos, phi);
      p_int[1] = radius * npy_scalar(j->f_sin, j->d_sin, phi);
      p_int[2] = z_int;
      double arg[3];
      for (int q = 0; q < 3; q++) arg[q] = two_pi_hz * ot + tremor_phase[q];
      npy1(j->f_sin, j->d_sin, arg, arg, 3, 8);
      for (int q = 0; q < 3; q++) {
        p_int[q] = p_int[q] + tremor_m * arg[q];
        double fq = p_int[q] - tips[0][q];
        fq = fq * j->hand_k;
        fq = fq - j->hand_d * vel[q];
        hand_force[q] = fq;
      }
      ring_k = (ring_k + 1) % depth;
      felt[ring_k] = hand_force[2];
      op_t = ot + j->dt;
    }
    /* world.step(motor, hand) */
    {
      double qfrc[2][3];
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) {
          applied[r][q] = clip(tau_motor[r][q], j->sim_limit[q]);
          d->ctrl[j->act[r][q]] = applied[r][q];
        }
      coulomb_torque((const JobHeader *)j, d, qfrc);
      for (int q = 0; q < 3; q++) /* J^T F */
        qfrc[0][q] += (jac[0][q] * hand_force[0] + jac[1][q] * hand_force[1]) + jac[2][q] * hand_force[2];
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) d->qfrc_applied[j->vadr[r][q]] = qfrc[r][q];
      for (int s = 0; s < j->substeps; s++) mj_step(m, d);
      jac_valid = 0;
    }
    for (int q = 0; q < 3; q++) {
      j->mot_m[o3 + q] = applied[0][q];
      j->mot_s[o3 + q] = applied[1][q];
    }
  }
}

/* Run envs [first, first + count) one after the other; returns 0. */
int fl_run_envs(const FlJob *job, int first, int count) {
  for (int e = first; e < first + count && e < job->nenv; e++) run_env(job, e);
  return 0;
}

size_t fl_job_size(void) { return sizeof(FlJob); }

/* ---- autonomous execution: the slave following the command, 1 ms periods between policy steps ----

   The same computation as execution/runner.py with a single-env TouchWorld (SimSlaveDevice:
   the idle master held by -0.05·ω), control/CommandFollower and execution/watchdog.py, for
   the periods between two policy steps; the policy and the command generator stay in Python.
   Watchdog reasons come back as codes that Python words as the watchdog does. */

typedef struct {
  double theta[3], omega[3], tau_res[3], theta_prev[3], lpf_y[3];
  double applied[3]; /* slave torque applied over the last period */
  double cmd[9];
  int64_t sat_count[3];
  int64_t stop_step;
  int stopped, reason, reason_joint, ev;
  double reason_value;
  double cur_height;
} FrEnv;

/* Watchdog stop codes, in the order of execution/watchdog.py StopCode (checked by name at load). */
#define WD_CODES(X) X(NONE) X(COMMAND) X(PREDICTION) X(STATE) X(TORQUE) X(OVER) X(UNDER) X(SATURATION)
#define WD_ENUM(n) WD_##n,
enum { WD_CODES(WD_ENUM) WD_COUNT };

typedef struct {
  JOB_HEADER
  /* command hold and 1 ms LPF */
  int linear, lpf_per_ms;
  double lpf_k;
  /* watchdog */
  double wd_lo[3], wd_hi[3], wd_sat_level[3], wd_damping;
  int64_t wd_sat_steps;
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

static int all_finite(const double *x, int n) {
  for (int i = 0; i < n; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}

/* What one tick needs from the policy side: the commands the hold moves between (for frames
   k0 - 1 and k0 + period - 1), the tick's phase k - k0 in the policy step, and the prediction
   the watchdog checks at this tick (pred != NULL: the tick it reached the command). */
typedef struct {
  const double *xp, *xn;
  int phase, period, delta;
  const double *pred;
  int npred;
} FrHold;

/* One 1 ms servo tick of env e at frame k: the command of this frame (hold, latency, 1 ms LPF),
   the slave's encoders, the estimator and the slave law, the watchdog, the ground truth, the
   world step and the recording. The batch segments and the real-time thread both call it. */
static void fr_tick(const FrJob *j, int e, int k, const FrHold *h) {
  const mjModel *m = j->m;
  mjData *d = j->d[e];
  FrEnv *s = j->env + e;
  const int T = j->nsteps;
  const double *xp = h->xp, *xn = h->xn;
  {
    if (s->ev < j->nev && j->ev_step[s->ev] == k) {
      s->cur_height = j->ev_height[(size_t)s->ev * j->nenv + e];
      d->mocap_pos[3 * j->paper_mocap + 2] = s->cur_height;
      s->ev++;
    }
    /* the command of this frame */
    double x_now[9];
    if (h->phase < h->delta) {
      for (int i = 0; i < 9; i++) x_now[i] = xp[i];
    } else if (j->linear) {
      const double w = (double)(h->phase + 1) / h->period; /* (phase + 1) / policy period */
      for (int i = 0; i < 9; i++) x_now[i] = xp[i] + w * (xn[i] - xp[i]);
    } else {
      for (int i = 0; i < 9; i++) x_now[i] = xn[i];
    }
    if (j->lpf_per_ms && k > 0) {
      for (int i = 0; i < 9; i++) s->cmd[i] = j->lpf_k * s->cmd[i] + (1.0 - j->lpf_k) * x_now[i];
    } else {
      for (int i = 0; i < 9; i++) s->cmd[i] = x_now[i];
    }
    /* device.get_observation: the slave's encoders */
    const double *nz = j->noise + ((size_t)e * T + k) * 6 + 3;
    double theta[3];
    for (int q = 0; q < 3; q++) theta[q] = encoder((const JobHeader *)j, d->qpos[j->qadr[1][q]], nz[q]);
    /* follower.step: estimator.update, then the slave law */
    double jgw[3], tau_dis[3], g[3], f[3], tau_ref[3], tau_motor[3];
    for (int q = 0; q < 3; q++) {
      s->theta[q] = theta[q];
      double dd = s->theta[q] - s->theta_prev[q];
      dd = dd * j->pd_g;
      s->omega[q] = s->omega[q] * j->pd_a;
      s->omega[q] = s->omega[q] + dd;
      s->theta_prev[q] = s->theta[q];
      jgw[q] = s->omega[q] * j->j_n_g[q];
      double u = s->applied[q] + jgw[q];
      double bu = u * j->lp_b;
      s->lpf_y[q] = s->lpf_y[q] * j->lp_a;
      s->lpf_y[q] = s->lpf_y[q] + bu;
      tau_dis[q] = s->lpf_y[q] - jgw[q];
    }
    {
      double c23 = s->theta[1] + s->theta[2], c2 = s->theta[1];
      npy1(j->f_cos, j->d_cos, &c23, &c23, 1, 8);
      npy1(j->f_cos, j->d_cos, &c2, &c2, 1, 8);
      g[0] = 0.0;
      g[2] = c23 * j->grav_b;
      g[1] = c2 * j->grav_a;
      g[1] = g[1] + g[2];
      for (int q = 0; q < 3; q++) {
        s->tau_res[q] = tau_dis[q] - g[q];
        f[q] = s->omega[q] / j->omega_s;
      }
      npy1(j->f_tanh, j->d_tanh, f, f, 3, 8);
      for (int q = 0; q < 3; q++) {
        f[q] = f[q] * j->nom_coulomb[q];
        f[q] = f[q] + j->viscous[q] * s->omega[q];
        s->tau_res[q] = s->tau_res[q] - f[q];
      }
    }
    for (int q = 0; q < 3; q++) {
      tau_ref[q] = j->half_jkp[q] * (s->cmd[q] - s->theta[q]) + j->half_jkd[q] * (s->cmd[3 + q] - s->omega[q]) -
                   j->half_kf * (s->cmd[6 + q] + s->tau_res[q]);
      tau_motor[q] = clip(tau_ref[q] + tau_dis[q], j->ctrl_limit[q]);
    }
    /* watchdog.check */
    {
      const int running = !s->stopped;
      int sustained[3], over[3], under[3], bad = 0;
      for (int q = 0; q < 3; q++) {
        const int saturated = fabs(tau_motor[q]) >= j->wd_sat_level[q];
        if (running) s->sat_count[q] = saturated ? s->sat_count[q] + 1 : 0;
        sustained[q] = s->sat_count[q] >= j->wd_sat_steps;
        over[q] = s->theta[q] > j->wd_hi[q];
        under[q] = s->theta[q] < j->wd_lo[q];
        bad |= sustained[q] | over[q] | under[q];
      }
      const int check_pred = h->pred != NULL && h->npred > 0;
      const int cmd_ok = all_finite(s->cmd, 9), pred_ok = !check_pred || all_finite(h->pred, h->npred);
      const int state_ok = all_finite(s->theta, 3) && all_finite(s->omega, 3);
      const int torque_ok = all_finite(tau_motor, 3);
      bad |= !cmd_ok | !pred_ok | !state_ok | !torque_ok;
      if (bad && running) {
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
          value = s->theta[joint];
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
    }
    /* world.truth() before the step */
    const size_t o3 = ((size_t)e * T + k) * 3, o9 = ((size_t)e * T + k) * 9, o1 = (size_t)e * T + k;
    for (int q = 0; q < 3; q++) {
      j->th[o3 + q] = d->qpos[j->qadr[1][q]];
      j->paper[o3 + q] = -d->qfrc_constraint[j->vadr[1][q]];
      j->pen_tip[o3 + q] = d->site_xpos[3 * j->tip_site[1] + q] - j->base_offset[1][q];
    }
    j->contact[o1] = contact_normal_force((const JobHeader *)j, d);
    j->height[o1] = s->cur_height;
    /* device.send_action(watchdog.safe_torque(...)): the world steps both devices */
    {
      double motor[2][3], qfrc[2][3];
      for (int q = 0; q < 3; q++) {
        double hold = -j->wd_damping * s->omega[q];
        if (!isfinite(hold)) hold = 0.0;
        motor[1][q] = s->stopped ? hold : tau_motor[q];
        motor[0][q] = -0.05 * d->qvel[j->vadr[0][q]];
      }
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) {
          double a = clip(motor[r][q], j->sim_limit[q]);
          if (r == 1) s->applied[q] = a;
          d->ctrl[j->act[r][q]] = a;
        }
      coulomb_torque((const JobHeader *)j, d, qfrc);
      for (int r = 0; r < 2; r++)
        for (int q = 0; q < 3; q++) d->qfrc_applied[j->vadr[r][q]] = qfrc[r][q];
      for (int st = 0; st < j->substeps; st++) mj_step(m, d);
    }
    /* recording */
    for (int q = 0; q < 3; q++) {
      j->obs[o9 + q] = s->theta[q];
      j->obs[o9 + 3 + q] = s->omega[q];
      j->obs[o9 + 6 + q] = s->tau_res[q];
      j->ref[o3 + q] = tau_ref[q];
      j->mot[o3 + q] = s->applied[q];
      j->dis[o3 + q] = tau_dis[q];
    }
    for (int i = 0; i < 9; i++) j->cmd_rec[o9 + i] = s->cmd[i];
  }
}

static void run_segment(const FrJob *j, int e) {
  const double *pred = j->npred > 0 ? j->pred + (size_t)e * j->npred : NULL;
  for (int k = j->k0; k < j->k0 + j->nseg && k < j->nsteps; k++) {
    const int phase = k - j->k0;
    const FrHold h = {j->x_prev + 9 * e, j->x_next + 9 * e, phase, j->nseg, j->delta,
                      phase == j->delta ? pred : NULL, j->npred};
    fr_tick(j, e, k, &h);
  }
}

int fr_run_segment(const FrJob *job, int first, int count) {
  for (int e = first; e < first + count && e < job->nenv; e++) run_segment(job, e);
  return 0;
}

size_t fr_job_size(void) { return sizeof(FrJob); }
size_t fr_env_size(void) { return sizeof(FrEnv); }


/* ---- the servo tick in real time: a C thread on absolute clock_nanosleep deadlines ----

   sim-realtime runs fr_tick (the batch runner's tick) once per millisecond of the wall
   clock, in its own thread, with no Python in it. Every `period` ticks it publishes the
   measured S_res to the policy (in Python, in a thread of its own) through a seqlock and
   wakes it with a semaphore; the policy's answer (the command x for frame k0 + period - 1
   and its predictions) comes back through a second seqlock and is taken at tick k0 + delta,
   or when it comes if later (counted late); until then the previous command goes on. A
   request still unanswered at the next one is a policy miss. Python asks the loop to end
   (stop) or says the policy raised (policy_failed: the watchdog's damped hold from the next
   tick). Tick start times (CLOCK_MONOTONIC, ns) go to start_ns for the timing figures. */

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
  int64_t *start_ns;     /* (nticks) */
  int64_t *taken_tick;   /* (nticks / period + 1) tick at which request i's answer was taken, -1 */
  void *wake;            /* sem_t, made by rt_start */
  void *thread;          /* pthread_t */
  const FrJob *job;
} RtShared;

static inline int64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void *rt_main(void *arg) {
  RtShared *sh = (RtShared *)arg;
  const FrJob *j = sh->job;
  FrEnv *s = j->env;
  const int P = sh->period, delta = sh->delta;
  double xp[9], xn[9], pred[18];
  memcpy(xn, s->cmd, sizeof xn); /* the start pose until the first command */
  memcpy(xp, xn, sizeof xp);
  int64_t k0 = 0;
  int pending = 0;
  struct timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (int64_t k = 0; k < sh->nticks; k++) {
    next.tv_nsec += 1000000;
    if (next.tv_nsec >= 1000000000L) {
      next.tv_nsec -= 1000000000L;
      next.tv_sec += 1;
    }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {
    }
    sh->start_ns[k] = now_ns();
    if (__atomic_load_n(&sh->stop, __ATOMIC_ACQUIRE)) break;
    if (__atomic_load_n(&sh->policy_failed, __ATOMIC_ACQUIRE) && !s->stopped) {
      s->stopped = 1; /* reason WD_NONE: Python words it ("policy raised ...") */
      s->stop_step = k;
    }
    if (k % P == 0) {
      if (pending) sh->policy_misses++;
      memcpy(xp, xn, sizeof xp); /* the last command goes on until the new one is taken */
      __atomic_store_n(&sh->req_seq, sh->req_seq + 1, __ATOMIC_RELEASE);
      __atomic_thread_fence(__ATOMIC_SEQ_CST);
      sh->req_k = k;
      memcpy(sh->s_res, s->theta, 3 * sizeof(double)); /* S_res of frame k - 1 */
      memcpy(sh->s_res + 3, s->omega, 3 * sizeof(double));
      memcpy(sh->s_res + 6, s->tau_res, 3 * sizeof(double));
      __atomic_store_n(&sh->req_seq, sh->req_seq + 1, __ATOMIC_RELEASE);
      sem_post((sem_t *)sh->wake);
      k0 = k;
      pending = 1;
      sh->requests++;
    }
    const double *check = NULL;
    if (pending && k - k0 >= delta) {
      const uint64_t a = __atomic_load_n(&sh->ans_seq, __ATOMIC_ACQUIRE);
      if (!(a & 1) && sh->ans_k == k0) {
        double x[9], p[18];
        memcpy(x, sh->x_next, sizeof x);
        memcpy(p, sh->pred, sizeof p);
        __atomic_thread_fence(__ATOMIC_ACQUIRE);
        if (__atomic_load_n(&sh->ans_seq, __ATOMIC_ACQUIRE) == a) { /* a consistent copy */
          memcpy(xn, x, sizeof xn);
          memcpy(pred, p, sizeof pred);
          pending = 0;
          check = pred;
          if (k - k0 > delta) sh->late++;
          sh->taken_tick[k0 / P] = k;
        }
      }
    }
    const FrHold h = {xp, xn, (int)(k - k0), P, delta, check, sh->npred};
    fr_tick(j, 0, (int)k, &h);
    __atomic_store_n(&sh->tick, k + 1, __ATOMIC_RELEASE);
  }
  sem_post((sem_t *)sh->wake); /* let the policy thread see the end */
  return NULL;
}

/* Start the loop thread (SCHED_FIFO 50 when allowed: sh->fifo says which); 0 on success. */
int rt_start(RtShared *sh) {
  sem_t *sem = (sem_t *)malloc(sizeof(sem_t));
  pthread_t *th = (pthread_t *)malloc(sizeof(pthread_t));
  if (!sem || !th || sem_init(sem, 0, 0) != 0) return -1;
  sh->wake = sem;
  sh->thread = th;
  pthread_attr_t attr;
  pthread_attr_init(&attr);
  struct sched_param prm = {.sched_priority = 50};
  pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
  pthread_attr_setschedpolicy(&attr, SCHED_FIFO);
  pthread_attr_setschedparam(&attr, &prm);
  sh->fifo = pthread_create(th, &attr, rt_main, sh) == 0;
  pthread_attr_destroy(&attr);
  if (!sh->fifo && pthread_create(th, NULL, rt_main, sh) != 0) return -2; /* not allowed: SCHED_OTHER */
  return 0;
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

/* ---- the boundary with Python ----

   The layout of every struct Python fills (name, offset, size of each field), so that the
   ctypes mirrors in fastloop.py / fastrun.py are checked field by field at load time, and
   the watchdog's stop codes by name (execution/watchdog.py StopCode has the same). */

typedef struct {
  const char *name;
  size_t offset, size;
} FieldInfo;

#define FI(T, f) {#f, offsetof(T, f), sizeof(((T *)0)->f)}
#define HEADER_FIELDS(T) \
  FI(T, f_tanh), FI(T, f_sin), FI(T, f_cos), FI(T, d_tanh), FI(T, d_sin), FI(T, d_cos), FI(T, m), \
  FI(T, d), FI(T, nenv), FI(T, nsteps), FI(T, substeps), FI(T, pyramidal), FI(T, qadr), \
  FI(T, vadr), FI(T, act), FI(T, tip_site), FI(T, paper_mocap), FI(T, base_offset), FI(T, quantum), \
  FI(T, sim_coulomb), FI(T, coulomb_smoothing), FI(T, sim_limit), FI(T, pd_a), FI(T, pd_g), \
  FI(T, lp_a), FI(T, lp_b), FI(T, j_n_g), FI(T, grav_a), FI(T, grav_b), FI(T, nom_coulomb), \
  FI(T, viscous), FI(T, omega_s), FI(T, half_jkp), FI(T, half_jkd), FI(T, half_kf), \
  FI(T, ctrl_limit)

static const FieldInfo FL_JOB_FIELDS[] = {
  HEADER_FIELDS(FlJob), FI(FlJob, l1), FI(FlJob, l2), FI(FlJob, dt), FI(FlJob, hand_k),
  FI(FlJob, hand_d), FI(FlJob, force_gain), FI(FlJob, descend_speed), FI(FlJob, settle_s),
  FI(FlJob, period), FI(FlJob, amplitude), FI(FlJob, center), FI(FlJob, press), FI(FlJob, radius),
  FI(FlJob, z_int0), FI(FlJob, tremor_m), FI(FlJob, two_pi_hz), FI(FlJob, tremor_phase),
  FI(FlJob, delay_steps), FI(FlJob, theta0), FI(FlJob, lpf_y0), FI(FlJob, tau_rest),
  FI(FlJob, noise), FI(FlJob, nev), FI(FlJob, ev_step), FI(FlJob, ev_height), FI(FlJob, obs),
  FI(FlJob, act_rec), FI(FlJob, ref_m), FI(FlJob, ref_s), FI(FlJob, mot_m), FI(FlJob, mot_s),
  FI(FlJob, dis_m), FI(FlJob, dis_s), FI(FlJob, th_m), FI(FlJob, th_s), FI(FlJob, hand),
  FI(FlJob, paper), FI(FlJob, contact), FI(FlJob, pen_tip), FI(FlJob, height),
  FI(FlJob, stylus_tip), FI(FlJob, contact_time), FI(FlJob, felt), FI(FlJob, maxdepth),
  {NULL, 0, 0}};
static const FieldInfo FR_JOB_FIELDS[] = {
  HEADER_FIELDS(FrJob), FI(FrJob, linear), FI(FrJob, lpf_per_ms), FI(FrJob, lpf_k),
  FI(FrJob, wd_lo), FI(FrJob, wd_hi), FI(FrJob, wd_sat_level), FI(FrJob, wd_damping),
  FI(FrJob, wd_sat_steps), FI(FrJob, k0), FI(FrJob, nseg), FI(FrJob, npred), FI(FrJob, delta),
  FI(FrJob, x_prev), FI(FrJob, x_next), FI(FrJob, pred), FI(FrJob, noise), FI(FrJob, nev),
  FI(FrJob, ev_step), FI(FrJob, ev_height), FI(FrJob, env), FI(FrJob, obs), FI(FrJob, cmd_rec),
  FI(FrJob, ref), FI(FrJob, mot), FI(FrJob, dis), FI(FrJob, th), FI(FrJob, paper),
  FI(FrJob, contact), FI(FrJob, pen_tip), FI(FrJob, height), {NULL, 0, 0}};
static const FieldInfo FR_ENV_FIELDS[] = {
  FI(FrEnv, theta), FI(FrEnv, omega), FI(FrEnv, tau_res), FI(FrEnv, theta_prev), FI(FrEnv, lpf_y),
  FI(FrEnv, applied), FI(FrEnv, cmd), FI(FrEnv, sat_count), FI(FrEnv, stop_step),
  FI(FrEnv, stopped), FI(FrEnv, reason), FI(FrEnv, reason_joint), FI(FrEnv, ev),
  FI(FrEnv, reason_value), FI(FrEnv, cur_height), {NULL, 0, 0}};

static const FieldInfo RT_SHARED_FIELDS[] = {
  FI(RtShared, req_seq), FI(RtShared, req_k), FI(RtShared, s_res), FI(RtShared, ans_seq), FI(RtShared, ans_k),
  FI(RtShared, x_next), FI(RtShared, pred), FI(RtShared, stop), FI(RtShared, policy_failed),
  FI(RtShared, period), FI(RtShared, delta), FI(RtShared, npred), FI(RtShared, fifo), FI(RtShared, nticks),
  FI(RtShared, tick), FI(RtShared, requests), FI(RtShared, policy_misses), FI(RtShared, late),
  FI(RtShared, start_ns), FI(RtShared, taken_tick), FI(RtShared, wake), FI(RtShared, thread), FI(RtShared, job),
  {NULL, 0, 0}};

/* The fields of struct `name` ("FlJob", "FrJob", "FrEnv"), ending in {NULL, 0, 0}; NULL if unknown. */
const FieldInfo *bil_layout(const char *name) {
  if (strcmp(name, "FlJob") == 0) return FL_JOB_FIELDS;
  if (strcmp(name, "FrJob") == 0) return FR_JOB_FIELDS;
  if (strcmp(name, "FrEnv") == 0) return FR_ENV_FIELDS;
  if (strcmp(name, "RtShared") == 0) return RT_SHARED_FIELDS;
  return NULL;
}

size_t bil_struct_size(const char *name) {
  if (strcmp(name, "FlJob") == 0) return sizeof(FlJob);
  if (strcmp(name, "FrJob") == 0) return sizeof(FrJob);
  if (strcmp(name, "FrEnv") == 0) return sizeof(FrEnv);
  if (strcmp(name, "RtShared") == 0) return sizeof(RtShared);
  return 0;
}

/* The name of watchdog stop code `code` (WD_*), NULL past the last one. */
const char *bil_stop_code_name(int code) {
#define WD_NAME(n) #n,
  static const char *names[] = {WD_CODES(WD_NAME)};
  return code >= 0 && code < WD_COUNT ? names[code] : NULL;
}
