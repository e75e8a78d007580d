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
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fastloop.h"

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
  npy1(h->law.f_tanh, h->law.d_tanh, &qfrc[0][0], &qfrc[0][0], 6, 8);
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) qfrc[r][q] = qfrc[r][q] * -h->sim_coulomb[r][q];
}

/* kinematics.jacobian for one master angle vector */
static void jacobian(const FlJob *j, const double th[3], double jac[3][3]) {
  double t23 = th[1] + th[2];
  double l1c2 = j->l1 * npy_scalar(j->law.f_cos, j->law.d_cos, th[1]);
  double l2c23 = j->l2 * npy_scalar(j->law.f_cos, j->law.d_cos, t23);
  double drho3 = -j->l2 * npy_scalar(j->law.f_sin, j->law.d_sin, t23);
  double drho2 = -j->l1 * npy_scalar(j->law.f_sin, j->law.d_sin, th[1]) + drho3;
  double rho = l1c2 + l2c23;
  double c1 = npy_scalar(j->law.f_cos, j->law.d_cos, th[0]), s1 = npy_scalar(j->law.f_sin, j->law.d_sin, th[0]);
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


/* Reset env e's controller, operator and paper to the job's start (ctrl.reset, operator reset). */
void fl_begin(const FlJob *j, int e, FlEnv *st) {
  mjData *d = j->d[e];
  const int depth = (int)j->delay_steps[e] + 1;
  double *felt = j->felt + (size_t)e * j->maxdepth;
  st->hand_force[0] = st->hand_force[1] = st->hand_force[2] = 0.0;
  st->jac_valid = st->ring_k = st->phase = st->drawing = st->ramped = st->ev = 0; /* phase 0 DESCEND */
  st->z_int = j->z_int0[e];
  st->draw_start = INFINITY;
  st->op_t = 0.0;
  st->cur_height = d->mocap_pos[3 * j->paper_mocap + 2];
  j->contact_time[e] = NAN;
  for (int i = 0; i < depth; i++) felt[i] = 0.0;
  /* ctrl.reset: estimator at theta0, DOB primed with the nominal gravity; tau_applied = tau_rest */
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) {
      st->theta[r][q] = j->theta0[3 * e + q];
      st->theta_prev[r][q] = st->theta[r][q];
      st->omega[r][q] = 0.0;
      st->tau_res[r][q] = 0.0;
      st->applied[r][q] = j->tau_rest[6 * e + 3 * r + q];
    }
  for (int r = 0; r < 2; r++)
    for (int q = 0; q < 3; q++) st->lpf_y[r][q] = j->lpf_y0[6 * e + 3 * r + q];
}

/* One 1 ms teleoperation tick of env e at frame k: encoders, estimator and the 4ch law, the
   recording, the virtual operator, the world step. The batch (run_env) and the real-time
   thread (servo_rt.c) both call it. */
void fl_tick(const FlJob *j, int e, int k, FlEnv *st) {
  const mjModel *m = j->m;
  mjData *d = j->d[e];
  const int T = j->nsteps;
  /* controller state: rows 0 master, 1 slave */
  double(*theta)[3] = st->theta, (*omega)[3] = st->omega, (*tau_res)[3] = st->tau_res;
  double(*theta_prev)[3] = st->theta_prev, (*lpf_y)[3] = st->lpf_y, (*applied)[3] = st->applied;
  double tau_dis[2][3], tau_ref[2][3], tau_motor[2][3];
  double *hand_force = st->hand_force, (*jac)[3] = st->jac;
  int jac_valid = st->jac_valid;
  /* operator */
  const int delay = (int)j->delay_steps[e];
  const int depth = delay + 1;
  double *felt = j->felt + (size_t)e * j->maxdepth;
  int ring_k = st->ring_k, phase = st->phase, drawing = st->drawing, ramped = st->ramped;
  double z_int = st->z_int, draw_start = st->draw_start, op_t = st->op_t;
  const double period = j->period[e], amplitude = j->amplitude[e], center = j->center[e];
  const double press = j->press[e], radius = j->radius[e], tremor_m = j->tremor_m[e];
  const double two_pi_hz = j->two_pi_hz[e], *tremor_phase = j->tremor_phase + 3 * e;
  int ev = st->ev;
  double cur_height = st->cur_height;
  const double *noise = j->noise + (size_t)e * T * 6;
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
  /* ctrl.advance: estimator.update (both robots), then the 4ch law */
  for (int r = 0; r < 2; r++)
    est_update(&j->law, enc[r], applied[r], theta[r], omega[r], theta_prev[r], lpf_y[r], tau_dis[r]);
  est_rfob(&j->law, 2, &theta[0][0], &omega[0][0], &tau_dis[0][0], &tau_res[0][0]);
  law_4ch(&j->law, (const double(*)[3])theta, (const double(*)[3])omega, (const double(*)[3])tau_res,
          (const double(*)[3])tau_dis, tau_ref, tau_motor);
  if (j->wd_state) { /* watchdog.check, then its damped hold once stopped (safe_torque) */
    WdState *ws = j->wd_state + 2 * e;
    for (int r = 0; r < 2; r++) {
      wd_check(&j->wd, &ws[r], k, theta[r], omega[r], tau_motor[r], NULL, NULL, 0);
      wd_safe(&j->wd, &ws[r], omega[r], tau_motor[r], tau_motor[r]);
    }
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
    double phi = center + amp * npy_scalar(j->law.f_sin, j->law.d_sin, 2 * M_PI * tau / period);
    double r = radius; /* WipeOperator: radius0 + min(tau/Ts, 1)·sweep·sin(2π tau/Ts) */
    if (j->sweep_m != 0.0) {
      double grow = tau / j->sweep_period;
      if (grow > 1.0) grow = 1.0;
      r = radius + grow * j->sweep_m * npy_scalar(j->law.f_sin, j->law.d_sin, 2 * M_PI * tau / j->sweep_period);
    }
    double p_int[3];
    p_int[0] = r * npy_scalar(j->law.f_cos, j->law.d_cos, phi);
    p_int[1] = r * npy_scalar(j->law.f_sin, j->law.d_sin, phi);
    p_int[2] = z_int;
    double arg[3];
    for (int q = 0; q < 3; q++) arg[q] = two_pi_hz * ot + tremor_phase[q];
    npy1(j->law.f_sin, j->law.d_sin, arg, arg, 3, 8);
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
  st->jac_valid = jac_valid;
  st->ring_k = ring_k;
  st->phase = phase;
  st->drawing = drawing;
  st->ramped = ramped;
  st->z_int = z_int;
  st->draw_start = draw_start;
  st->op_t = op_t;
  st->ev = ev;
  st->cur_height = cur_height;
}

static void run_env(const FlJob *j, int e) {
  FlEnv st;
  fl_begin(j, e, &st);
  for (int k = 0; k < j->nsteps; k++) fl_tick(j, e, k, &st);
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


/* One 1 ms servo tick of env e at frame k: the command of this frame (hold, latency, 1 ms LPF),
   the slave's encoders, the estimator and the slave law, the watchdog, the ground truth, the
   world step and the recording. The batch segments and the real-time thread both call it. */
void fr_tick(const FrJob *j, int e, int k, const FrHold *h) {
  const mjModel *m = j->m;
  mjData *d = j->d[e];
  FrEnv *s = j->env + e;
  const int T = j->nsteps;
  {
    if (s->ev < j->nev && j->ev_step[s->ev] == k) {
      s->cur_height = j->ev_height[(size_t)s->ev * j->nenv + e];
      d->mocap_pos[3 * j->paper_mocap + 2] = s->cur_height;
      s->ev++;
    }
    /* the command of this frame */
    hold_command(j->linear, j->lpf_per_ms, j->lpf_k, h->xp, h->xn, h->phase, h->period, h->delta, k == 0, s->cmd);
    /* device.get_observation: the slave's encoders */
    const double *nz = j->noise + ((size_t)e * T + k) * 6 + 3;
    double theta[3];
    for (int q = 0; q < 3; q++) theta[q] = encoder((const JobHeader *)j, d->qpos[j->qadr[1][q]], nz[q]);
    /* follower.step: estimator.update, then the slave law; watchdog.check */
    double tau_dis[3], tau_ref[3], tau_motor[3];
    est_update(&j->law, theta, s->applied, s->theta, s->omega, s->theta_prev, s->lpf_y, tau_dis);
    est_rfob(&j->law, 1, s->theta, s->omega, tau_dis, s->tau_res);
    law_follow(&j->law, s->cmd, s->theta, s->omega, s->tau_res, tau_dis, tau_ref, tau_motor);
    wd_check(&j->wd, &s->wd, k, s->theta, s->omega, tau_motor, s->cmd, h->pred, h->npred);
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
      wd_safe(&j->wd, &s->wd, s->omega, tau_motor, motor[1]);
      for (int q = 0; q < 3; q++) motor[0][q] = -0.05 * d->qvel[j->vadr[0][q]];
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
