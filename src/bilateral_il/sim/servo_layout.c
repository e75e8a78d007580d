/* The boundary with Python: the layout of every struct Python fills (name, offset, size of
   each field), so that the ctypes mirrors (sim/fastloop.py, sim/fastrun.py, runtime/servo.py,
   runtime/hdservo.py) are checked field by field at load time, and the enums by name
   (execution/watchdog.py StopCode, runtime/hdservo.py HsStatus). */

#include <stddef.h>
#include <string.h>

#include "fastloop.h"
#include "servo_handoff.h"
#include "servo_hd.h"

typedef struct {
  const char *name;
  size_t offset, size;
} FieldInfo;

#define FI(T, f) {#f, offsetof(T, f), sizeof(((T *)0)->f)}
#define HEADER_FIELDS(T) \
  FI(T, law), FI(T, m), FI(T, d), FI(T, nenv), FI(T, nsteps), FI(T, substeps), FI(T, pyramidal), \
  FI(T, qadr), FI(T, vadr), FI(T, act), FI(T, tip_site), FI(T, paper_mocap), FI(T, base_offset), \
  FI(T, quantum), FI(T, sim_coulomb), FI(T, coulomb_smoothing), FI(T, sim_limit)

static const FieldInfo LAW_FIELDS[] = {
  FI(Law, f_tanh), FI(Law, f_sin), FI(Law, f_cos), FI(Law, d_tanh), FI(Law, d_sin), FI(Law, d_cos),
  FI(Law, pd_a), FI(Law, pd_g), FI(Law, lp_a), FI(Law, lp_b), FI(Law, j_n_g), FI(Law, grav_a),
  FI(Law, grav_b), FI(Law, nom_coulomb), FI(Law, viscous), FI(Law, omega_s), FI(Law, half_jkp),
  FI(Law, half_jkd), FI(Law, half_kf), FI(Law, ctrl_limit), {NULL, 0, 0}};
static const FieldInfo WD_CONFIG_FIELDS[] = {
  FI(WdConfig, lo), FI(WdConfig, hi), FI(WdConfig, sat_level), FI(WdConfig, damping),
  FI(WdConfig, sat_steps), {NULL, 0, 0}};
static const FieldInfo WD_STATE_FIELDS[] = {
  FI(WdState, sat_count), FI(WdState, stop_step), FI(WdState, stopped), FI(WdState, reason),
  FI(WdState, reason_joint), FI(WdState, reason_value), {NULL, 0, 0}};
static const FieldInfo FL_JOB_FIELDS[] = {
  HEADER_FIELDS(FlJob), FI(FlJob, l1), FI(FlJob, l2), FI(FlJob, dt), FI(FlJob, hand_k),
  FI(FlJob, hand_d), FI(FlJob, force_gain), FI(FlJob, descend_speed), FI(FlJob, settle_s),
  FI(FlJob, sweep_m), FI(FlJob, sweep_period),
  FI(FlJob, period), FI(FlJob, amplitude), FI(FlJob, center), FI(FlJob, press), FI(FlJob, radius),
  FI(FlJob, z_int0), FI(FlJob, tremor_m), FI(FlJob, two_pi_hz), FI(FlJob, tremor_phase),
  FI(FlJob, delay_steps), FI(FlJob, theta0), FI(FlJob, lpf_y0), FI(FlJob, tau_rest),
  FI(FlJob, noise), FI(FlJob, nev), FI(FlJob, ev_step), FI(FlJob, ev_height), FI(FlJob, obs),
  FI(FlJob, act_rec), FI(FlJob, ref_m), FI(FlJob, ref_s), FI(FlJob, mot_m), FI(FlJob, mot_s),
  FI(FlJob, dis_m), FI(FlJob, dis_s), FI(FlJob, th_m), FI(FlJob, th_s), FI(FlJob, hand),
  FI(FlJob, paper), FI(FlJob, contact), FI(FlJob, pen_tip), FI(FlJob, height),
  FI(FlJob, stylus_tip), FI(FlJob, contact_time), FI(FlJob, felt), FI(FlJob, maxdepth),
  FI(FlJob, wd_state), FI(FlJob, wd), FI(FlJob, wd_hold_ticks), {NULL, 0, 0}};
static const FieldInfo FR_JOB_FIELDS[] = {
  HEADER_FIELDS(FrJob), FI(FrJob, linear), FI(FrJob, lpf_per_ms), FI(FrJob, lpf_k), FI(FrJob, wd),
  FI(FrJob, k0), FI(FrJob, nseg), FI(FrJob, npred), FI(FrJob, delta),
  FI(FrJob, x_prev), FI(FrJob, x_next), FI(FrJob, pred), FI(FrJob, noise), FI(FrJob, nev),
  FI(FrJob, ev_step), FI(FrJob, ev_height), FI(FrJob, env), FI(FrJob, obs), FI(FrJob, cmd_rec),
  FI(FrJob, ref), FI(FrJob, mot), FI(FrJob, dis), FI(FrJob, th), FI(FrJob, paper),
  FI(FrJob, contact), FI(FrJob, pen_tip), FI(FrJob, height), {NULL, 0, 0}};
static const FieldInfo FR_ENV_FIELDS[] = {
  FI(FrEnv, theta), FI(FrEnv, omega), FI(FrEnv, tau_res), FI(FrEnv, theta_prev), FI(FrEnv, lpf_y),
  FI(FrEnv, applied), FI(FrEnv, cmd), FI(FrEnv, wd), FI(FrEnv, ev), FI(FrEnv, cur_height), {NULL, 0, 0}};
static const FieldInfo RT_SHARED_FIELDS[] = {
  FI(RtShared, req_seq), FI(RtShared, req_k), FI(RtShared, s_res), FI(RtShared, ans_seq), FI(RtShared, ans_k),
  FI(RtShared, x_next), FI(RtShared, pred), FI(RtShared, stop), FI(RtShared, policy_failed),
  FI(RtShared, period), FI(RtShared, delta), FI(RtShared, npred), FI(RtShared, fifo), FI(RtShared, nticks),
  FI(RtShared, tick), FI(RtShared, requests), FI(RtShared, policy_misses), FI(RtShared, late),
  FI(RtShared, start_ns), FI(RtShared, taken_tick), FI(RtShared, wake), FI(RtShared, thread), FI(RtShared, job),
  {NULL, 0, 0}};
static const FieldInfo HANDOFF_FIELDS[] = {
  FI(Handoff, xp), FI(Handoff, xn), FI(Handoff, pred), FI(Handoff, k0), FI(Handoff, pending), {NULL, 0, 0}};
static const FieldInfo HD_SERVO_FIELDS[] = {
  FI(HdServo, lib), FI(HdServo, hdBeginFrame), FI(HdServo, hdEndFrame), FI(HdServo, hdMakeCurrentDevice),
  FI(HdServo, hdEnable), FI(HdServo, hdDisable), FI(HdServo, hdGetDoublev), FI(HdServo, hdSetDoublev),
  FI(HdServo, hdGetError), FI(HdServo, hdCheckCalibration), FI(HdServo, hdScheduleAsynchronous),
  FI(HdServo, hdUnschedule), FI(HdServo, hdStartScheduler), FI(HdServo, hdStopScheduler),
  FI(HdServo, ndev), FI(HdServo, follow), FI(HdServo, handle), FI(HdServo, law), FI(HdServo, wd),
  FI(HdServo, linear), FI(HdServo, lpf_per_ms), FI(HdServo, lpf_k), FI(HdServo, joint_map),
  FI(HdServo, torque_map), FI(HdServo, torque_back), FI(HdServo, torque_limit),
  FI(HdServo, device_limit_mnm), FI(HdServo, prime_ticks), FI(HdServo, ramp_ticks),
  FI(HdServo, hold_ticks), FI(HdServo, steps), FI(HdServo, nstart), FI(HdServo, rest_tol),
  FI(HdServo, sh), FI(HdServo, obs), FI(HdServo, act), FI(HdServo, cmd_rec), FI(HdServo, ref),
  FI(HdServo, mot), FI(HdServo, dis), FI(HdServo, start_ns), FI(HdServo, stop_request),
  FI(HdServo, done), FI(HdServo, status), FI(HdServo, problem_dev), FI(HdServo, err_code),
  FI(HdServo, err_internal), FI(HdServo, calib), FI(HdServo, k), FI(HdServo, j), FI(HdServo, stop_at),
  FI(HdServo, sched), FI(HdServo, motion), FI(HdServo, theta0), FI(HdServo, theta), FI(HdServo, omega),
  FI(HdServo, tau_res), FI(HdServo, theta_prev), FI(HdServo, lpf_y), FI(HdServo, applied),
  FI(HdServo, cmd), FI(HdServo, wds), FI(HdServo, ho), {NULL, 0, 0}};

#define STRUCTS(X) \
  X(Law, LAW_FIELDS) X(WdConfig, WD_CONFIG_FIELDS) X(WdState, WD_STATE_FIELDS) X(FlJob, FL_JOB_FIELDS) \
  X(FrJob, FR_JOB_FIELDS) X(FrEnv, FR_ENV_FIELDS) X(RtShared, RT_SHARED_FIELDS) X(Handoff, HANDOFF_FIELDS) \
  X(HdServo, HD_SERVO_FIELDS)

/* The fields of struct `name` (one of STRUCTS), ending in {NULL, 0, 0}; NULL if unknown. */
const FieldInfo *bil_layout(const char *name) {
#define LAYOUT(T, F) \
  if (strcmp(name, #T) == 0) return F;
  STRUCTS(LAYOUT)
  return NULL;
}

size_t bil_struct_size(const char *name) {
#define SIZE(T, F) \
  if (strcmp(name, #T) == 0) return sizeof(T);
  STRUCTS(SIZE)
  return 0;
}

/* The name of watchdog stop code `code` (WD_*), NULL past the last one. */
const char *bil_stop_code_name(int code) {
#define WD_NAME(n) #n,
  static const char *names[] = {WD_CODES(WD_NAME)};
  return code >= 0 && code < WD_COUNT ? names[code] : NULL;
}
