/* A stand-in for OpenHaptics' libHD.so, for tests: the HD calls bilateral_il uses, with the
 * real constant values and C signatures (HD/hd.h, HD/hdDefines.h), its own 1 kHz scheduler
 * thread and simple joint dynamics per device (inertia, damping, no gravity):
 *
 *     J q'' = tau_motor (only while HD_FORCE_OUTPUT is enabled) - b q' + tau_hand
 *
 * in HD joints, tau in N m (HD_CURRENT_JOINT_TORQUE is in mN m), plus gravity on the shoulder
 * and elbow, -a cos q2 and -b cos q3 (FAKE_HD_GRAVITY="a,b", default the controllers' nominal
 * 0.0731,0.0241 N m: in HD joints our model tau_g2 = a cos th2 + b cos(th2+th3), tau_g3 =
 * b cos(th2+th3) becomes exactly this, since th2 = q2, th2 + th3 = q3), and rest stops
 * q2 >= 0.3, q3 >= -0.5 rad (the arm rests there with force off; it starts there). Devices are named by the
 * environment variable FAKE_HD_DEVICES ("master,slave"; default "Default Device").
 * FAKE_HD_UNCALIBRATED names devices whose hdCheckCalibration says they need an update.
 * FAKE_HD_HAND="name,joint,amp_rad,freq_hz,k_nm_rad,d_nms" adds a hand on one HD joint: a
 * spring-damper towards amp*sin(2 pi f (t - 0.2 s)) from t = 0.2 s on (the operator, for teleop
 * tests; still before, so the devices are at rest while the runtime primes its controller).
 * FAKE_HD_MOVING names devices that drift at 0.5 rad/s on joint 1 (not at rest).
 * FAKE_HD_STATE=path: on hdStartScheduler, hdEnable, hdDisableDevice and at exit, each device's final state is written
 * there, one line per device: "name force_enabled t1 t2 t3 frames errors" (t = last
 * commanded torque, mN m). Tests in the same process read the state with fakehd_*().
 * FAKE_HD_JITTER_US=N: the scheduler wakes up to N µs late each period (pseudo-random, the
 * schedule stays absolute), as a loaded machine's would. FAKE_HD_DEAD="name,after_ms": from
 * then on the device stops answering: its frame, read and write calls fail with
 * HD_COMM_ERROR and its angles freeze (hdDisable still reaches it). FAKE_HD_STALL_MS=T: after
 * T ms the scheduler stops calling the servo callbacks (it keeps its thread; hdStopScheduler
 * still ends it), as a servo loop that hangs.
 * Build: gcc -shared -fPIC -O2 -o libHD.so fake_hd.c -lpthread -lm
 */
#define _GNU_SOURCE
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDerror;
typedef unsigned int HDCallbackCode;
typedef unsigned char HDboolean;
typedef unsigned short HDushort;
typedef unsigned long HDSchedulerHandle;
typedef double HDdouble;
typedef const char *HDstring;
typedef HDCallbackCode (*HDSchedulerCallback)(void *pUserData);
typedef struct {
    HDerror errorCode;
    int internalErrorCode;
    HHD hHD;
} HDErrorInfo;

#define HD_SUCCESS 0x0000
#define HD_INVALID_ENUM 0x0100
#define HD_INVALID_OPERATION 0x0103
#define HD_BAD_HANDLE 0x0104
#define HD_DEVICE_FAULT 0x0300
#define HD_COMM_ERROR 0x0302
#define HD_ILLEGAL_BEGIN 0x0400
#define HD_ILLEGAL_END 0x0401
#define HD_INVALID_HANDLE 0xFFFFFFFF
#define HD_CALLBACK_DONE 0
#define HD_CALLBACK_CONTINUE 1
#define HD_CURRENT_JOINT_ANGLES 0x2100
#define HD_CURRENT_JOINT_TORQUE 0x2703
#define HD_FORCE_OUTPUT 0x4000
#define HD_CALIBRATION_OK 0x5000
#define HD_CALIBRATION_NEEDS_UPDATE 0x5001

#define MAX_DEV 4
#define MAX_CB 8
#define DT 0.001

typedef struct {
    char name[64];
    int exists, open, force, in_frame, calibrated, moving;
    long dead_after; /* tick from which it stops answering; -1 never */
    double q[3], qd[3], tau_mnm[3];
    double hand[5]; /* amp, freq, k, d (joint in hand_joint) */
    int hand_joint, has_hand;
    long frames, errors;
    long enabled_at; /* frames closed when force output was last enabled; -1 never */
} Device;

static Device dev[MAX_DEV];
static int n_dev = -1;
static HHD current = HD_INVALID_HANDLE;
static HDErrorInfo last_error = {HD_SUCCESS, 0, HD_INVALID_HANDLE};
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static HDSchedulerCallback cbs[MAX_CB];
static void *cb_data[MAX_CB];
static int n_cb = 0, running = 0;
static pthread_t thread;
static double sim_t = 0.0;
static double inertia = 1.0e-3, damping = 2.0e-3, grav_a = 0.0731, grav_b = 0.0241;
static const double q_stop[3] = {-10.0, 0.3, -0.5}; /* lower rest stops (base: none) */
static long ticks = 0;
static long jitter_us = 0, stall_after = -1;
static unsigned long lcg = 12345;

static void set_error(HDerror code) {
    last_error.errorCode = code;
    last_error.hHD = current;
}

static int listed(const char *env, const char *name) {
    const char *v = getenv(env);
    if (!v) return 0;
    char buf[512];
    strncpy(buf, v, sizeof buf - 1);
    buf[sizeof buf - 1] = 0;
    for (char *tok = strtok(buf, ","); tok; tok = strtok(NULL, ","))
        if (strcmp(tok, name) == 0) return 1;
    return 0;
}

static void load_devices(void) {
    if (n_dev >= 0) return;
    n_dev = 0;
    const char *v = getenv("FAKE_HD_DEVICES");
    char buf[512];
    strncpy(buf, v ? v : "Default Device", sizeof buf - 1);
    buf[sizeof buf - 1] = 0;
    for (char *tok = strtok(buf, ","); tok && n_dev < MAX_DEV; tok = strtok(NULL, ",")) {
        memset(&dev[n_dev], 0, sizeof(Device));
        strncpy(dev[n_dev].name, tok, 63);
        dev[n_dev].exists = 1;
        n_dev++;
    }
    for (int i = 0; i < n_dev; i++) {
        dev[i].calibrated = !listed("FAKE_HD_UNCALIBRATED", dev[i].name);
        dev[i].moving = listed("FAKE_HD_MOVING", dev[i].name);
        dev[i].dead_after = -1;
        for (int j = 0; j < 3; j++) dev[i].q[j] = j ? q_stop[j] : 0.0;
    }
    const char *jt = getenv("FAKE_HD_JITTER_US");
    jitter_us = jt ? atol(jt) : 0;
    const char *st = getenv("FAKE_HD_STALL_MS");
    stall_after = st ? atol(st) : -1;
    const char *dd = getenv("FAKE_HD_DEAD");
    if (dd) {
        char name[64];
        long after;
        if (sscanf(dd, "%63[^,],%ld", name, &after) == 2)
            for (int i = 0; i < n_dev; i++)
                if (strcmp(dev[i].name, name) == 0) dev[i].dead_after = after;
    }
    const char *g = getenv("FAKE_HD_GRAVITY");
    if (g) sscanf(g, "%lf,%lf", &grav_a, &grav_b);
    const char *h = getenv("FAKE_HD_HAND");
    if (h) {
        char name[64];
        int j;
        double a, f, k, d;
        if (sscanf(h, "%63[^,],%d,%lf,%lf,%lf,%lf", name, &j, &a, &f, &k, &d) == 6)
            for (int i = 0; i < n_dev; i++)
                if (strcmp(dev[i].name, name) == 0) {
                    dev[i].has_hand = 1;
                    dev[i].hand_joint = j;
                    dev[i].hand[0] = a, dev[i].hand[1] = f, dev[i].hand[2] = k, dev[i].hand[3] = d;
                }
    }
}

static Device *get(HHD h) {
    if (h >= (HHD)n_dev || !dev[h].open) return NULL;
    return &dev[h];
}

/* the device stopped answering: the call fails (HD_COMM_ERROR) */
static int dead(Device *d) {
    if (d->dead_after < 0 || ticks < d->dead_after) return 0;
    d->errors++;
    set_error(HD_COMM_ERROR);
    return 1;
}

static void write_state(void) {
    const char *path = getenv("FAKE_HD_STATE");
    if (!path || n_dev <= 0) return;
    FILE *f = fopen(path, "w");
    if (!f) return;
    for (int i = 0; i < n_dev; i++)
        fprintf(f, "%s %d %.9g %.9g %.9g %ld %ld\n", dev[i].name, dev[i].force, dev[i].tau_mnm[0],
                dev[i].tau_mnm[1], dev[i].tau_mnm[2], dev[i].frames, dev[i].errors);
    fclose(f);
}

__attribute__((destructor)) static void at_exit(void) { write_state(); }

/* one physics step of every open device (semi-implicit Euler) */
static void physics(void) {
    for (int i = 0; i < n_dev; i++) {
        Device *d = &dev[i];
        if (!d->open) continue;
        for (int j = 0; j < 3; j++) {
            double tau = d->force ? d->tau_mnm[j] / 1000.0 : 0.0;
            if (d->has_hand && d->hand_joint == j) {
                double t = sim_t - 0.2, target = t > 0 ? d->hand[0] * sin(2.0 * M_PI * d->hand[1] * t) : 0.0;
                tau += d->hand[2] * (target - d->q[j]) - d->hand[3] * d->qd[j];
            }
            if (j == 1) tau -= grav_a * cos(d->q[1]);
            if (j == 2) tau -= grav_b * cos(d->q[2]);
            d->qd[j] += DT * (tau - damping * d->qd[j]) / inertia;
            if (d->moving && j == 0) d->qd[j] = 0.5;
            d->q[j] += DT * d->qd[j];
            if (d->q[j] < q_stop[j]) d->q[j] = q_stop[j], d->qd[j] = d->qd[j] > 0 ? d->qd[j] : 0.0;
        }
    }
    sim_t += DT;
}

static void *scheduler(void *arg) {
    (void)arg;
    struct sched_param sp = {.sched_priority = 50}; /* as OpenHaptics' servo thread; ignored if not allowed */
    pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    while (1) {
        pthread_mutex_lock(&mu);
        int go = running;
        pthread_mutex_unlock(&mu);
        if (!go) break;
        for (int c = 0; c < n_cb && !(stall_after >= 0 && ticks >= stall_after); c++) {
            if (!cbs[c]) continue;
            if (cbs[c](cb_data[c]) == HD_CALLBACK_DONE) cbs[c] = NULL;
        }
        pthread_mutex_lock(&mu);
        physics();
        ticks++;
        pthread_mutex_unlock(&mu);
        next.tv_nsec += 1000000;
        if (next.tv_nsec >= 1000000000) next.tv_nsec -= 1000000000, next.tv_sec++;
        struct timespec wake = next;
        if (jitter_us > 0) { /* wake late by 0 .. jitter_us */
            lcg = lcg * 6364136223846793005UL + 1442695040888963407UL;
            wake.tv_nsec += (long)((lcg >> 33) % (unsigned long)(jitter_us + 1)) * 1000;
            if (wake.tv_nsec >= 1000000000) wake.tv_nsec -= 1000000000, wake.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &wake, NULL);
    }
    return NULL;
}

/* ---- HD API ---------------------------------------------------------------------------- */
HHD hdInitDevice(HDstring name) {
    load_devices();
    const char *want = name ? name : "Default Device";
    for (int i = 0; i < n_dev; i++)
        if (strcmp(dev[i].name, want) == 0) { /* opened at rest on its stops (stylus in the inkwell) */
            for (int j = 0; j < 3; j++) dev[i].q[j] = j ? q_stop[j] : 0.0, dev[i].qd[j] = 0.0;
            dev[i].open = 1;
            dev[i].enabled_at = -1;
            current = (HHD)i;
            return (HHD)i;
        }
    set_error(HD_DEVICE_FAULT);
    return HD_INVALID_HANDLE;
}

void hdDisableDevice(HHD h) {
    Device *d = get(h);
    if (!d) return set_error(HD_BAD_HANDLE);
    write_state();
    d->open = 0;
}

void hdMakeCurrentDevice(HHD h) {
    if (!get(h)) return set_error(HD_BAD_HANDLE);
    current = h;
}

HHD hdGetCurrentDevice(void) { return current; }

void hdBeginFrame(HHD h) {
    Device *d = get(h);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (dead(d)) return;
    if (d->in_frame) return set_error(HD_ILLEGAL_BEGIN);
    d->in_frame = 1;
}

void hdEndFrame(HHD h) {
    Device *d = get(h);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (dead(d)) return;
    if (!d->in_frame) return set_error(HD_ILLEGAL_END);
    d->in_frame = 0;
    d->frames++;
}

void hdEnable(HDenum cap) {
    Device *d = get(current);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (cap != HD_FORCE_OUTPUT) return set_error(HD_INVALID_ENUM);
    d->force = 1;
    d->enabled_at = d->frames;
    write_state(); /* so a test sees when a session is running (force on) */
}

void hdDisable(HDenum cap) {
    Device *d = get(current);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (cap != HD_FORCE_OUTPUT) return set_error(HD_INVALID_ENUM);
    d->force = 0;
}

HDboolean hdIsEnabled(HDenum cap) {
    Device *d = get(current);
    return d && cap == HD_FORCE_OUTPUT && d->force;
}

void hdGetDoublev(HDenum pname, HDdouble *params) {
    Device *d = get(current);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (pname != HD_CURRENT_JOINT_ANGLES) return set_error(HD_INVALID_ENUM);
    if (dead(d)) { /* the last angles it sent */
        for (int j = 0; j < 3; j++) params[j] = d->q[j];
        return;
    }
    pthread_mutex_lock(&mu);
    for (int j = 0; j < 3; j++) params[j] = d->q[j];
    pthread_mutex_unlock(&mu);
}

void hdSetDoublev(HDenum pname, const HDdouble *params) {
    Device *d = get(current);
    if (!d) return set_error(HD_BAD_HANDLE);
    if (pname != HD_CURRENT_JOINT_TORQUE) return set_error(HD_INVALID_ENUM);
    if (dead(d)) return;
    if (!d->in_frame) { /* real HD: state may only be set inside a frame */
        d->errors++;
        return set_error(HD_INVALID_OPERATION);
    }
    pthread_mutex_lock(&mu);
    for (int j = 0; j < 3; j++) d->tau_mnm[j] = params[j];
    pthread_mutex_unlock(&mu);
}

HDErrorInfo hdGetError(void) {
    HDErrorInfo e = last_error;
    last_error.errorCode = HD_SUCCESS;
    return e;
}

HDenum hdCheckCalibration(void) {
    Device *d = get(current);
    return d && d->calibrated ? HD_CALIBRATION_OK : HD_CALIBRATION_NEEDS_UPDATE;
}

void hdStartScheduler(void) {
    pthread_mutex_lock(&mu);
    int was = running;
    running = 1;
    if (!was) sim_t = 0.0; /* the hand's clock starts with the scheduler */
    pthread_mutex_unlock(&mu);
    if (!was) pthread_create(&thread, NULL, scheduler, NULL);
    write_state();
}

void hdStopScheduler(void) {
    pthread_mutex_lock(&mu);
    int was = running;
    running = 0;
    pthread_mutex_unlock(&mu);
    if (was) pthread_join(thread, NULL);
}

HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, HDushort priority) {
    (void)priority;
    for (int c = 0; c < MAX_CB; c++)
        if (!cbs[c]) {
            cb_data[c] = data;
            cbs[c] = cb;
            if (c >= n_cb) n_cb = c + 1;
            return (HDSchedulerHandle)c;
        }
    return (HDSchedulerHandle)-1;
}

void hdUnschedule(HDSchedulerHandle h) {
    if (h < MAX_CB) cbs[h] = NULL;
}

/* ---- for tests ---------------------------------------------------------------------------- */
static Device *by_name(const char *name) {
    load_devices();
    for (int i = 0; i < n_dev; i++)
        if (strcmp(dev[i].name, name) == 0) return &dev[i];
    return NULL;
}

int fakehd_force_enabled(const char *name) {
    Device *d = by_name(name);
    return d ? d->force : -1;
}

void fakehd_last_torque_mnm(const char *name, double *out) {
    Device *d = by_name(name);
    for (int j = 0; j < 3; j++) out[j] = d ? d->tau_mnm[j] : NAN;
}

void fakehd_set_joint_angles(const char *name, const double *q) {
    Device *d = by_name(name);
    if (!d) return;
    pthread_mutex_lock(&mu);
    for (int j = 0; j < 3; j++) d->q[j] = q[j], d->qd[j] = 0.0;
    pthread_mutex_unlock(&mu);
}

void fakehd_joint_angles(const char *name, double *out) {
    Device *d = by_name(name);
    for (int j = 0; j < 3; j++) out[j] = d ? d->q[j] : NAN;
}

long fakehd_frames(const char *name) {
    Device *d = by_name(name);
    return d ? d->frames : -1;
}

long fakehd_force_enabled_at(const char *name) {
    Device *d = by_name(name);
    return d ? d->enabled_at : -2;
}

long fakehd_errors(const char *name) {
    Device *d = by_name(name);
    return d ? d->errors : -1;
}

long fakehd_ticks(void) { return ticks; }

void fakehd_reset(void) { /* forget all devices; the next hdInitDevice rereads the environment */
    hdStopScheduler();
    for (int c = 0; c < MAX_CB; c++) cbs[c] = NULL;
    n_cb = 0;
    n_dev = -1;
    sim_t = 0.0;
    ticks = 0;
    current = HD_INVALID_HANDLE;
    last_error.errorCode = HD_SUCCESS;
}
