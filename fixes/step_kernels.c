/* slswf's per-step kernels: three loops of the per-step callback (slswf/engines/lammps/engine.py),
 * the peak tracking over every particle of a rank, the beam's split over the runs of pixels under
 * it (into every particle, or into those it reaches only), and adding a surface law's heat where it
 * is not zero, in C so that each is one or two passes
 * over memory instead of numpy's several, with no temporary arrays; and the ray cast of what the
 * beam sees from above, which a moving bed casts again at every output. Built at first use by slswf/core/native.py
 * with the machine's C compiler and loaded with ctypes; without a compiler slswf runs the same
 * operations in numpy. Each kernel does numpy's floating-point operations, in the same order, on
 * the same operands, so that both give the same numbers to the bit (tests/test_native.py). Only the
 * loops where this gains are here: numpy's own min and max are faster than a plain C loop, and
 * adding a law's heat for every particle into the heat flow and its ledger term is as fast in
 * numpy (it is limited by memory, not by the operations: measured at 1e5 particles).
 *
 * Compiled without -ffast-math and with -ffp-contract=off: no reassociation, no fused multiply-add,
 * which would change the last bits. Arrays are contiguous float64 / int64, as the caller checks. */
#include <math.h>
#include <stdint.h>

/* Tracker.observe: a particle hotter than its peak takes the temperature as its peak and t as its
 * time; one at or above t_fuse that was hotter than its peak and never fused takes t as its fusion
 * time, on a step whose hottest particle reaches t_fuse (numpy: the largest temperature, NaN if any
 * is, >= t_fuse; NaN is flagged by the guard, not fused). NaN is hotter than nothing. */
void slswf_observe(const double *temperature, int64_t n, double t, double t_fuse, double *peak, double *t_peak,
                   double *t_fused) {
    double hottest = -INFINITY;
    for (int64_t i = 0; i < n; i++) {
        const double T = temperature[i];
        if (T != T) {
            hottest = NAN;
            break;
        }
        if (T > hottest) hottest = T;
    }
    const int stamp = hottest >= t_fuse;
    for (int64_t i = 0; i < n; i++) {
        const double T = temperature[i];
        if (T > peak[i]) {
            if (stamp && t_fused[i] < 0.0 && T >= t_fuse) t_fused[i] = t;
            peak[i] = T;
            t_peak[i] = t;
        }
    }
}

/* One run's power: (cum[j1] - cum[j0]) * g, rounded in numpy's order (_run_sums: the difference
 * first, then the product). */
static inline double run_power(const double *cum, int32_t j0, int32_t j1, double g) {
    const double d = cum[j1] - cum[j0];
    return d * g;
}

/* The surface split of a separable beam (SurfaceExposure.split_separable): for the runs of pixel
 * rows i0..i1-1 (row_runs[i]..row_runs[i + 1] - 1 are row i's), each run takes
 * s = (cum[j1] - cum[j0]) * gx[row - i0], written to sums (in the order of the runs, from
 * row_runs[i0]) and added into absorbed[owner] in that order (as np.bincount adds its weights);
 * absorbed (n values, zeroed by the caller) is then multiplied by a. The caller sums `sums` with
 * numpy (pairwise), so that the transmitted power, a small difference of two large sums, is the
 * same to the bit too. Columns and owners are int32: a run is 12 bytes to read (and 8 to write),
 * against 24 as int64; the pass streams through memory, so bytes are its time. */
void slswf_laser_runs(const int64_t *row_runs, const int32_t *run_j0, const int32_t *run_j1, const int32_t *owner,
                      int64_t i0, int64_t i1, const double *gx, const double *cum, double a, double *absorbed, int64_t n,
                      double *sums) {
    int64_t m = 0;
    for (int64_t i = i0; i < i1; i++) {
        const double g = gx[i - i0];
        for (int64_t k = row_runs[i]; k < row_runs[i + 1]; k++) {
            const double s = run_power(cum, run_j0[k], run_j1[k], g);
            absorbed[owner[k]] += s;
            sums[m++] = s;
        }
    }
    for (int64_t i = 0; i < n; i++) absorbed[i] *= a;
}

/* A surface law's heat (a Sparse rate: `v` at positions `at`, each once) into the heat flow and its
 * ledger term: heatflow[at] += v; ledger[at] += v * dt, the product rounded first (numpy's dense
 * `heatflow += q` and `ledger += q * dt` with q zero elsewhere give the same numbers: x + 0.0 is
 * x). Either array may be NULL. */
void slswf_add_heat_at(double *heatflow, double *ledger, const int64_t *at, const double *v, int64_t m, double dt) {
    for (int64_t k = 0; k < m; k++) {
        const int64_t i = at[k];
        const double q = v[k];
        if (heatflow) heatflow[i] += q;
        if (ledger) {
            const double e = q * dt;
            ledger[i] += e;
        }
    }
}

/* slswf_laser_runs for a beam narrower than the bed, which heats a few of a rank's particles: the
 * same products, added into acc[owner] (n values, zero on entry and again on return, with
 * mark: n bytes, zero on entry and on return) in the same order; the particles touched are listed
 * in at[0..m) in the order first met, and values[q] = acc[at[q]] * a. Returns m. The same numbers as
 * slswf_laser_runs gives those particles (the others get 0), without a pass over all n. */
int64_t slswf_laser_runs_at(const int64_t *row_runs, const int32_t *run_j0, const int32_t *run_j1, const int32_t *owner,
                            int64_t i0, int64_t i1, const double *gx, const double *cum, double a, double *acc,
                            unsigned char *mark, int64_t *at, double *values, double *sums) {
    int64_t m = 0, r = 0;
    for (int64_t i = i0; i < i1; i++) {
        const double g = gx[i - i0];
        for (int64_t k = row_runs[i]; k < row_runs[i + 1]; k++) {
            const double s = run_power(cum, run_j0[k], run_j1[k], g);
            const int32_t o = owner[k];
            if (!mark[o]) {
                mark[o] = 1;
                at[m++] = o;
            }
            acc[o] += s;
            sums[r++] = s;
        }
    }
    for (int64_t q = 0; q < m; q++) {
        const int64_t o = at[q];
        values[q] = acc[o] * a;
        acc[o] = 0.0;
        mark[o] = 0;
    }
    return m;
}

/* A check of the compiled arithmetic, run once after loading (slswf/core/native.py): a product
 * rounded before a subtraction (x * x - y: 0 without a fused multiply-add for x = 1 + 2^-30,
 * y = 1 + 2^-29), a sum in its written order ((big + 1) - big: 0), and NaN unequal to itself. The
 * values come as arguments, so that the compiler cannot fold them. */
void slswf_arithmetic(double x, double y, double big, double nan_value, double *out) {
    const double p = x * x;
    out[0] = p - y;
    const double s = big + 1.0;
    out[1] = s + -big;
    out[2] = nan_value != nan_value ? 1.0 : 0.0;
}

/* geometry.ray_cast: the owner of each pixel seen from above. For every pixel centre inside a
 * sphere's disc, the height where the vertical ray meets the sphere, z + sqrt(r^2 - rho^2); the
 * highest hit owns the pixel, of equal heights the larger index (the spheres in index order, a
 * later one taking ties). numpy's operations on the same operands: the pixel centre
 * (ix + 0.5) h - x, rho^2 = dx dx + dy dy, inside where rho^2 <= r r. Each sphere's own square of
 * pixels around its centre's pixel holds every pixel of its disc (numpy takes one square for a
 * chunk of spheres, the largest's: the extra pixels are outside). The caller passes finite
 * centres and positive radii only; owner and best_z hold nx * ny pixels (flat: ix * ny + iy). */
void slswf_ray_cast(const double *xyz, const double *r, int64_t n, double h, int64_t nx, int64_t ny,
                    double *best_z, int64_t *owner) {
    for (int64_t p = 0; p < nx * ny; p++) {
        best_z[p] = -INFINITY;
        owner[p] = -1;
    }
    for (int64_t i = 0; i < n; i++) {
        const double x = xyz[3 * i], y = xyz[3 * i + 1], z = xyz[3 * i + 2], r2 = r[i] * r[i];
        const int64_t half = (int64_t)ceil(r[i] / h) + 1;
        const int64_t cx = (int64_t)floor(x / h), cy = (int64_t)floor(y / h);
        const int64_t ix0 = cx - half < 0 ? 0 : cx - half, ix1 = cx + half >= nx ? nx - 1 : cx + half;
        const int64_t iy0 = cy - half < 0 ? 0 : cy - half, iy1 = cy + half >= ny ? ny - 1 : cy + half;
        for (int64_t ix = ix0; ix <= ix1; ix++) {
            const double dx = ((double)ix + 0.5) * h - x;
            for (int64_t iy = iy0; iy <= iy1; iy++) {
                const double dy = ((double)iy + 0.5) * h - y;
                const double rho2 = dx * dx + dy * dy;
                if (!(rho2 <= r2))
                    continue;
                const double d = r2 - rho2;
                const double zhit = z + sqrt(d > 0.0 ? d : 0.0);
                const int64_t p = ix * ny + iy;
                if (zhit >= best_z[p]) {
                    best_z[p] = zhit;
                    owner[p] = i;
                }
            }
        }
    }
}
