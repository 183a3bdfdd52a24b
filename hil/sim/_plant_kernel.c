/* The plant's hot loops in C: the ride model's substep, its contact forces, the MR dampers,
 * the IMU's kinematics and low-pass and the sensor models, for hil/sim/kernel.py (ctypes).
 *
 * Each function mirrors the numpy code it replaces (hil/sim/vehicle.py, semi_active.py,
 * mr_damper.py, sensors.py, run.py, hil/iir.py) operation by operation, in the same order,
 * so the two agree to round-off: only the summation order inside numpy's matrix products
 * (BLAS) and its vectorised sin/cos/tanh may differ in the last bits. Build with
 * -ffp-contract=off: a fused multiply-add would be a different rounding from numpy's.
 * One call does a whole plant cycle (or a whole block of substeps): ctypes costs ~1 us.
 */
#include <math.h>
#include <string.h>

#ifndef HIL_KERNEL_SHA256
#define HIL_KERNEL_SHA256 ""
#endif

/* Bump when a struct or a signature changes (hil/sim/kernel.py checks it). */
#define HIL_KERNEL_ABI 2

#define NQ 7   /* degrees of freedom */
#define NX 14  /* state */
#define NW 17  /* zero-order-hold inputs */
#define NC 4   /* corners */
#define MAX_SECTIONS 4

/* Everything constant over a run. Mirrored by hil.sim.kernel._Model (ctypes). */
typedef struct {
    double phi[NX][NX];
    double road0[NX][NC];
    double road1[NX][NC];
    double gamma_ext[NX][NC];
    double gamma_pitch[NX];
    double gamma_nl[NX][2 * NC];
    double defl[NC][NQ];
    double kt[NC], ct[NC], tyre_static[NC], bump[NC], rebound[NC];
    double k_stop;
    double h;
    /* the rows q'' of x' = A x + Br zr + Bw w */
    double acc_a[NQ][NX];
    double acc_br[NQ][NC];
    double acc_bw[NQ][NW];
    /* MR damper */
    double c0, c_growth, yield0, yield_max, i_sat, v_smooth, i_min, i_max, lag;
    /* IMU and wheel sensors */
    double imu_offset[3];
    double gravity, deg_per_rad;
    double sos[MAX_SECTIONS][6];
    double zi_unit[MAX_SECTIONS][2];
    double accel_bias[3], accel_noise, accel_lsb;
    double gyro_bias_dps[3], gyro_noise_dps, gyro_lsb_dps;
    double wheel_noise, wheel_lsb, rolling_radius, radius_share;
    int n_sections; /* 0: no low-pass */
    int pad_;
} hil_model;

/* What a plant cycle carries over. Mirrored by hil.sim.kernel._State. */
typedef struct {
    double x[NX];
    double damper_time;
    double target[NC];
    double effective[NC];
    double commanded[NC];
    double zi_force[MAX_SECTIONS][2][3];
    double zi_rate[MAX_SECTIONS][2][3];
    double filter_started;
} hil_state;

/* A plant cycle's sample row (the cycle's first substep): offsets, in doubles. */
enum {
    ROW_X = 0, ROW_ZR = 14, ROW_W = 18, ROW_QDD = 35, ROW_SPEED = 42, ROW_FORCE = 43,
    ROW_RATE = 46, ROW_IMU_ACCEL = 49, ROW_IMU_RATE = 52, ROW_WHEEL = 55, ROW_CMD = 59,
    ROW_EFF = 63, ROW_DAMPER_FORCE = 67, ROW_TRAVEL_MM = 71, ROW_WIDTH = 75
};
/* Standard normal draws one sensor sample uses: accel 3, gyro 3, wheels 4. */
#define NOISE_PER_SAMPLE 10
#define PENDING_WIDTH 5

const char *hil_kernel_source_sha256(void) { return HIL_KERNEL_SHA256; }
int hil_kernel_abi(void) { return HIL_KERNEL_ABI; }

void hil_kernel_sizes(long *out)
{
    out[0] = (long)sizeof(hil_model);
    out[1] = (long)sizeof(hil_state);
    out[2] = ROW_WIDTH;
    out[3] = NOISE_PER_SAMPLE;
}

/* numpy's maximum: a NaN in either argument propagates, and -0.0 vs 0.0 keeps the first. */
static inline double np_max(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static inline double np_min(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

static inline double quantise(double x, double lsb)
{
    return lsb > 0 ? nearbyint(x / lsb) * lsb : x; /* np.round: half to even */
}

/* RideModel._contact: 4 stop forces, 4 lift-off corrections for state x. */
static void contact(const hil_model *m, const double *x, const double *zr,
                    const double *zr_dot, double *out)
{
    for (int c = 0; c < NC; c++) {
        double d = 0.0;
        for (int j = 0; j < NQ; j++)
            d += m->defl[c][j] * x[j];
        out[c] = m->k_stop * (np_max(-d - m->bump[c], 0.0) - np_max(d - m->rebound[c], 0.0));
        double tyre = m->tyre_static[c] + m->kt[c] * (zr[c] - x[3 + c])
                      + m->ct[c] * (zr_dot[c] - x[NQ + 3 + c]);
        out[NC + c] = np_max(-tyre, 0.0);
    }
}

static int any_nonzero(const double *v, int n)
{
    for (int i = 0; i < n; i++)
        if (v[i] != 0.0) /* NaN counts, as in numpy's any() */
            return 1;
    return 0;
}

/* RideModel.substep: x advanced in place, the step's input vector in w (17). */
static void substep(const hil_model *m, double *x, const double *zr0, const double *zr1,
                    const double *ext, double moment, double *w)
{
    double zr_dot[NC], lin[NX], pred[NX], nl[2 * NC], nl_end[2 * NC];
    for (int c = 0; c < NC; c++)
        zr_dot[c] = (zr1[c] - zr0[c]) / m->h;
    for (int i = 0; i < NX; i++) {
        double a = 0.0, b = 0.0, r = 0.0;
        for (int j = 0; j < NX; j++)
            a += m->phi[i][j] * x[j];
        for (int c = 0; c < NC; c++)
            b += m->road0[i][c] * zr0[c];
        for (int c = 0; c < NC; c++)
            r += m->road1[i][c] * zr1[c];
        lin[i] = a + b + r;
    }
    if (moment != 0.0)
        for (int i = 0; i < NX; i++)
            lin[i] += m->gamma_pitch[i] * moment;
    if (ext)
        for (int i = 0; i < NX; i++) {
            double e = 0.0;
            for (int c = 0; c < NC; c++)
                e += m->gamma_ext[i][c] * ext[c];
            lin[i] += e;
        }
    contact(m, x, zr0, zr_dot, nl);
    int started = any_nonzero(nl, 2 * NC);
    for (int i = 0; i < NX; i++) {
        if (started) {
            double g = 0.0;
            for (int c = 0; c < 2 * NC; c++)
                g += m->gamma_nl[i][c] * nl[c];
            pred[i] = lin[i] + g;
        } else {
            pred[i] = lin[i];
        }
    }
    contact(m, pred, zr1, zr_dot, nl_end);
    if (started || any_nonzero(nl_end, 2 * NC)) {
        for (int c = 0; c < 2 * NC; c++)
            nl[c] = 0.5 * (nl[c] + nl_end[c]);
        for (int i = 0; i < NX; i++) {
            double g = 0.0;
            for (int c = 0; c < 2 * NC; c++)
                g += m->gamma_nl[i][c] * nl[c];
            x[i] = lin[i] + g;
        }
    } else {
        memcpy(x, lin, sizeof lin);
    }
    for (int c = 0; c < NC; c++) {
        w[c] = zr_dot[c];
        w[NC + c] = ext ? ext[c] : 0.0;
    }
    w[2 * NC] = moment;
    memcpy(w + 2 * NC + 1, nl, sizeof nl);
}

/* The outputs at state x (RideModel.output_inputs, accelerations, imu_kinematics): the
 * input vector with the contact forces of that instant, q'' and the IMU's specific force
 * and angular rate before its low-pass. */
static void outputs(const hil_model *m, const double *x, const double *zr, const double *w_step,
                    double accel, double *w, double *qdd, double *force, double *rate)
{
    memcpy(w, w_step, NW * sizeof(double));
    contact(m, x, zr, w_step, w + 2 * NC + 1);
    for (int i = 0; i < NQ; i++) {
        double a = 0.0, b = 0.0, r = 0.0;
        for (int j = 0; j < NX; j++)
            a += m->acc_a[i][j] * x[j];
        for (int c = 0; c < NC; c++)
            b += m->acc_br[i][c] * zr[c];
        for (int j = 0; j < NW; j++)
            r += m->acc_bw[i][j] * w[j];
        qdd[i] = a + b + r;
    }
    double rx = m->imu_offset[0], ry = m->imu_offset[1], rz = m->imu_offset[2];
    double wx = x[NQ + 2], wy = x[NQ + 1];
    double pa = qdd[1], ra = qdd[2];
    double ax = accel + pa * rz + (wx * wy * ry - wy * wy * rx);
    double ay = -ra * rz + (wx * wy * rx - wx * wx * ry);
    double az = qdd[0] - pa * rx + ra * ry - (wx * wx + wy * wy) * rz;
    double pitch = x[1], roll = x[2];
    double gx = -m->gravity * sin(pitch);
    double gy = m->gravity * cos(pitch) * sin(roll);
    double gz = m->gravity * cos(pitch) * cos(roll);
    force[0] = ax + gx;
    force[1] = ay + gy;
    force[2] = az + gz;
    rate[0] = wx;
    rate[1] = wy;
    rate[2] = 0.0;
}

/* hil.iir.sosfilt_steps for one sample of 3 channels, the state zi updated. */
static void lowpass(const hil_model *m, double zi[MAX_SECTIONS][2][3], double *v)
{
    for (int ch = 0; ch < 3; ch++) {
        double u = v[ch];
        for (int s = 0; s < m->n_sections; s++) {
            const double *c = m->sos[s];
            double y = c[0] * u + zi[s][0][ch];
            zi[s][0][ch] = c[1] * u - c[4] * y + zi[s][1][ch];
            zi[s][1][ch] = c[2] * u - c[5] * y;
            u = y;
        }
        v[ch] = u;
    }
}

static void start_filter(const hil_model *m, double zi[MAX_SECTIONS][2][3], const double *v)
{
    for (int s = 0; s < m->n_sections; s++)
        for (int k = 0; k < 2; k++)
            for (int ch = 0; ch < 3; ch++)
                zi[s][k][ch] = m->zi_unit[s][k] * v[ch];
}

/* MRDamperParams.force_at_n at the effective currents. */
static void damper_force(const hil_model *m, const double *eff, const double *v, double *force)
{
    for (int c = 0; c < NC; c++) {
        double i = np_min(np_max(eff[c], m->i_min), m->i_max);
        double visc = m->c0 + m->c_growth * i;
        double yield = m->yield0 + m->yield_max * -expm1(-i / m->i_sat);
        force[c] = -(visc * v[c] + yield * tanh(v[c] / m->v_smooth));
    }
}

static void relax(const hil_model *m, hil_state *s, double dt)
{
    if (dt <= 0)
        return;
    if (m->lag == 0) {
        memcpy(s->effective, s->target, sizeof s->target);
        return;
    }
    double decay = exp(-dt / m->lag);
    for (int c = 0; c < NC; c++)
        s->effective[c] = s->target[c] + (s->effective[c] - s->target[c]) * decay;
}

/* MRDamper.step over dt with the delayed commands pending (rows of time, 4 currents):
 * returns how many of them fell due and were applied. */
static int damper_step(const hil_model *m, hil_state *s, double dt, const double *pending,
                       int n_pending)
{
    double end = s->damper_time + dt;
    int used = 0;
    while (used < n_pending && pending[used * PENDING_WIDTH] <= end) {
        const double *p = pending + used * PENDING_WIDTH;
        relax(m, s, p[0] - s->damper_time);
        if (p[0] > s->damper_time)
            s->damper_time = p[0];
        memcpy(s->target, p + 1, sizeof s->target);
        used++;
    }
    relax(m, s, end - s->damper_time);
    s->damper_time = end;
    return used;
}

/* RideModel.run: n substeps from the road zr (n + 1, 4), the pitch moments (n; NULL: none)
 * and the external per-corner forces ext (n rows of 4, ext_stride doubles apart: 0 for one
 * constant row; NULL: none); the state before each substep into states (n, 14), its input
 * vector into inputs (n, 17); x advanced. */
void hil_passive_block(const hil_model *m, double *x, int n, const double *zr,
                       const double *moment, const double *ext, int ext_stride,
                       double *states, double *inputs)
{
    for (int j = 0; j < n; j++) {
        memcpy(states + (long)j * NX, x, NX * sizeof(double));
        substep(m, x, zr + (long)j * NC, zr + (long)(j + 1) * NC,
                ext ? ext + (long)j * ext_stride : NULL, moment ? moment[j] : 0.0,
                inputs + (long)j * NW);
    }
}

/* hil.model.ceiling.rerun_modes: rows independent passive states x (rows, 14), each over
 * steps substeps on its own road zr (rows, steps + 1, 4) and pitch moments (rows, steps + 1,
 * the last unused; NULL: none); every n_sub-th substep (from the n_sub-th) the body truth at the state
 * before it (heave acceleration, pitch rate, roll rate) into modes (rows, 3, steps / n_sub). */
void hil_passive_rows(const hil_model *m, int rows, int steps, const double *x0,
                      const double *zr, const double *moment, int n_sub, double *modes)
{
    int n_out = steps / n_sub;
    for (int r = 0; r < rows; r++) {
        double x[NX], before[NX], w[NW], w_out[NW];
        memcpy(x, x0 + (long)r * NX, sizeof x);
        const double *road = zr + (long)r * (steps + 1) * NC;
        double *out = modes + (long)r * 3 * n_out;
        for (int j = 0; j < steps; j++) {
            memcpy(before, x, sizeof x);
            double mom = moment ? moment[(long)r * (steps + 1) + j] : 0.0;
            substep(m, x, road + (long)j * NC, road + (long)(j + 1) * NC, NULL, mom, w);
            if (j && j % n_sub == 0) {
                const double *z = road + (long)j * NC;
                memcpy(w_out, w, sizeof w);
                contact(m, before, z, w, w_out + 2 * NC + 1);
                double a = 0.0, b = 0.0, c = 0.0;
                for (int k = 0; k < NX; k++)
                    a += m->acc_a[0][k] * before[k];
                for (int k = 0; k < NC; k++)
                    b += m->acc_br[0][k] * z[k];
                for (int k = 0; k < NW; k++)
                    c += m->acc_bw[0][k] * w_out[k];
                int o = j / n_sub - 1;
                out[o] = a + b + c;
                out[n_out + o] = before[NQ + 1];
                out[2 * n_out + o] = before[NQ + 2];
            }
        }
    }
}

/* One closed-loop plant cycle (hil.harness.loop.plant.PlantNode.cycle): n substeps of the
 * ride with MR dampers from the road zr (n + 1, 4), the pitch moments (n,) and the
 * longitudinal accelerations (n,), the IMU's low-pass over every substep, and into row
 * (ROW_WIDTH) the first substep's outputs; with noise (NOISE_PER_SAMPLE standard normal
 * draws) also the sensors' readings. pending: the damper's delayed commands (time, 4
 * currents). Returns how many of them were applied. */
int hil_plant_cycle(const hil_model *m, hil_state *s, int n, const double *zr,
                    const double *speed, const double *accel, const double *moment,
                    const double *pending, int n_pending, const double *noise, double *row)
{
    int used = 0;
    memcpy(row + ROW_CMD, s->commanded, NC * sizeof(double));
    memcpy(row + ROW_EFF, s->effective, NC * sizeof(double));
    for (int j = 0; j < n; j++) {
        const double *z0 = zr + (long)j * NC;
        double before[NX], v[NC], force[NC], extra[NC], w[NW];
        double w_out[NW], qdd[NQ], imu_force[3], imu_rate[3];
        memcpy(before, s->x, sizeof before);
        for (int c = 0; c < NC; c++) {
            double d = 0.0;
            for (int k = 0; k < NQ; k++)
                d += m->defl[c][k] * s->x[NQ + k];
            v[c] = d;
        }
        damper_force(m, s->effective, v, force);
        for (int c = 0; c < NC; c++)
            extra[c] = force[c] + m->c0 * v[c];
        substep(m, s->x, z0, z0 + NC, extra, moment[j], w);
        used += damper_step(m, s, m->h, pending + used * PENDING_WIDTH, n_pending - used);
        outputs(m, before, z0, w, accel[j], w_out, qdd, imu_force, imu_rate);
        if (m->n_sections) {
            if (!s->filter_started) {
                start_filter(m, s->zi_force, imu_force);
                start_filter(m, s->zi_rate, imu_rate);
                s->filter_started = 1.0;
            }
            lowpass(m, s->zi_force, imu_force);
            lowpass(m, s->zi_rate, imu_rate);
        }
        if (j)
            continue;
        memcpy(row + ROW_X, before, NX * sizeof(double));
        memcpy(row + ROW_ZR, z0, NC * sizeof(double));
        memcpy(row + ROW_W, w_out, NW * sizeof(double));
        memcpy(row + ROW_QDD, qdd, NQ * sizeof(double));
        row[ROW_SPEED] = speed[0];
        memcpy(row + ROW_FORCE, imu_force, 3 * sizeof(double));
        memcpy(row + ROW_RATE, imu_rate, 3 * sizeof(double));
        memcpy(row + ROW_DAMPER_FORCE, force, NC * sizeof(double));
        for (int c = 0; c < NC; c++) {
            double d = 0.0;
            for (int k = 0; k < NQ; k++)
                d += m->defl[c][k] * before[k];
            row[ROW_TRAVEL_MM + c] = d * 1e3;
        }
        if (!noise)
            continue;
        /* hil.sim.sensors.imu_readout and measure_wheel_speeds, numpy's normal(0, s) being
         * 0 + s * z of the same standard normal z. */
        for (int c = 0; c < 3; c++) {
            double f = imu_force[c] + m->accel_bias[c];
            f = f + (0.0 + m->accel_noise * noise[c]);
            row[ROW_IMU_ACCEL + c] = quantise(f, m->accel_lsb);
            double r = imu_rate[c] * m->deg_per_rad + m->gyro_bias_dps[c];
            r = r + (0.0 + m->gyro_noise_dps * noise[3 + c]);
            row[ROW_IMU_RATE + c] = quantise(r, m->gyro_lsb_dps) / m->deg_per_rad;
        }
        for (int c = 0; c < NC; c++) {
            double load = m->tyre_static[c] + m->kt[c] * (z0[c] - before[3 + c])
                          + m->ct[c] * (w_out[c] - before[NQ + 3 + c]);
            load = np_max(load, 0.0);
            double deflection = (load - m->tyre_static[c]) / m->kt[c];
            double radius = m->rolling_radius - m->radius_share * deflection;
            double wheel = speed[0] * m->rolling_radius / radius;
            wheel = wheel + (0.0 + m->wheel_noise * noise[6 + c]);
            row[ROW_WHEEL + c] = np_max(quantise(wheel, m->wheel_lsb), 0.0);
        }
    }
    return used;
}
