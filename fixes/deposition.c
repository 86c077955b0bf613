/* The geometric deposition of slswf/core/deposition.py in C: spheres dropped one by one, falling and
   rolling without friction over those already placed until they are held. This is the same
   algorithm, operation for operation and in the same order, as the Python there, which is the
   reference and the fallback where no compiler is present. Both use only IEEE arithmetic (built
   with -ffp-contract=off: no fused multiply-add) and the C library's sqrt, sin, cos, atan2, acos and
   fmod, which Python's math module calls too, so that the two give the same centres to the bit
   (tests/test_native.py). A comment names the Python function that each C function mirrors.

   A constraint is an int64: j >= 0 is sphere j; the side walls and the plate are negative. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define EPS 1e-12      /* of the angle along a path: an event must lie beyond the start */
#define MAX_MOVES 200  /* falls and rolls of one sphere */
#define TOL 1e-9       /* how far below zero still counts as zero */
#define PI 3.141592653589793
#define NOTHING INT64_MIN
#define PARALLEL 1e-12 /* the Gram determinant of two contact normals below which they count as parallel */

enum { X0 = -1, X1 = -2, Y0 = -3, Y1 = -4, PLATE = -5 };

typedef struct { double x, y, z; } vec;

typedef struct {
    int64_t *ids, n, cap;
} column;

typedef struct {
    double L, W, cell, top;
    int64_t nx, ny, n;
    double *xyz, *r;
    column *cols;
    /* scratch of n each: neighbour ids, the coefficients of their roots along a path, the roots */
    int64_t *nb, *row;
    double *a, *b, *c, *base, *half, *plus, *minus;
    /* the walls of the sphere being dropped: normal and offset (deposition.py _walls) */
    vec wall_m[4];
    double wall_q[4];
} deposit;

typedef struct {  /* _circle's result */
    vec c0, e1, e2;
    double rho, phi0, phi_end;
} circle;

static vec v3(double x, double y, double z) { vec v = {x, y, z}; return v; }
static vec sub(vec u, vec v) { return v3(u.x - v.x, u.y - v.y, u.z - v.z); }
static double dot(vec u, vec v) { return u.x * v.x + u.y * v.y + u.z * v.z; }  /* _dot */
static double axis_dot(vec m, vec v) { return 0.0 + m.x * v.x + m.y * v.y + m.z * v.z; }  /* _axis_dot */
static vec scaled_down(vec v, double s) { return v3(v.x / s, v.y / s, v.z / s); }
static const vec DOWN = {0.0, 0.0, -1.0};
static const vec UP = {0.0, 0.0, 1.0};

static double py_mod(double x, double y) {  /* Python's float x % y */
    double m = fmod(x, y);
    if (m != 0.0) {
        if ((y < 0) != (m < 0)) m += y;
    } else {
        m = copysign(0.0, y);
    }
    return m;
}

static vec centre(const deposit *d, int64_t j) { return v3(d->xyz[3 * j], d->xyz[3 * j + 1], d->xyz[3 * j + 2]); }

/* --- columns (_Columns) --- */
static int64_t cell_of(const deposit *d, double x, double y) {
    int64_t cx = (int64_t)(x / d->cell), cy = (int64_t)(y / d->cell);
    if (cx < 0) cx = 0;
    if (cx > d->nx - 1) cx = d->nx - 1;
    if (cy < 0) cy = 0;
    if (cy > d->ny - 1) cy = d->ny - 1;
    return cx * d->ny + cy;
}

static int column_add(column *c, int64_t i) {
    if (c->n == c->cap) {
        int64_t cap = c->cap ? 2 * c->cap : 8;
        int64_t *ids = realloc(c->ids, (size_t)cap * sizeof *ids);
        if (!ids) return -1;
        c->ids = ids, c->cap = cap;
    }
    c->ids[c->n++] = i;
    return 0;
}

static void list_remove(int64_t *ids, int64_t *n, int64_t i) {  /* list.remove: the first i, order kept */
    for (int64_t k = 0; k < *n; k++)
        if (ids[k] == i) {
            memmove(ids + k, ids + k + 1, (size_t)(*n - k - 1) * sizeof *ids);
            (*n)--;
            return;
        }
}

static void set_centre(deposit *d, int64_t i, double x, double y, double z, double r) {
    d->xyz[3 * i] = x, d->xyz[3 * i + 1] = y, d->xyz[3 * i + 2] = z, d->r[i] = r;
}

static int add(deposit *d, int64_t i, double x, double y, double z, double r) {
    set_centre(d, i, x, y, z, r);
    return column_add(&d->cols[cell_of(d, x, y)], i);
}

static int64_t near(deposit *d, double x, double y, int64_t reach) {  /* fills d->nb */
    int64_t k = cell_of(d, x, y), cx = k / d->ny, cy = k % d->ny, n = 0;
    int64_t x0 = cx - reach > 0 ? cx - reach : 0, x1 = cx + reach + 1 < d->nx ? cx + reach + 1 : d->nx;
    int64_t y0 = cy - reach > 0 ? cy - reach : 0, y1 = cy + reach + 1 < d->ny ? cy + reach + 1 : d->ny;
    for (int64_t ix = x0; ix < x1; ix++)
        for (int64_t iy = y0; iy < y1; iy++) {
            column *c = &d->cols[ix * d->ny + iy];
            if (c->n) memcpy(d->nb + n, c->ids, (size_t)c->n * sizeof *d->nb);
            n += c->n;
        }
    return n;
}

/* --- roots along a circle --- */
/* _nearest on one list of roots: updates (best, which) */
static void nearest_of(const double *roots, int64_t m, double phi0, double sign, double span, double *best, int64_t *which) {
    double dk = INFINITY;
    int64_t k = -1;
    for (int64_t i = 0; i < m; i++) {
        double dd = py_mod(sign * (roots[i] - phi0), 2 * PI);
        if (EPS < dd && dd <= span && dd < dk) dk = dd, k = i;
    }
    if (k >= 0) {
        double phi = phi0 + sign * dk;
        if (sign * (phi - *best) < 0) *best = phi, *which = k;
    }
}

/* _nearest: base and half hold m rows; plus and minus are scratch of m */
static int64_t nearest(const double *base, const double *half, int64_t m, double phi0, double phi1, double *plus,
                       double *minus, double *phi) {
    double sign = phi1 >= phi0 ? 1.0 : -1.0, span = fabs(phi1 - phi0), best = phi1;
    int64_t which = -1;
    for (int64_t i = 0; i < m; i++) plus[i] = base[i] + half[i], minus[i] = base[i] - half[i];
    nearest_of(plus, m, phi0, sign, span, &best, &which);
    nearest_of(minus, m, phi0, sign, span, &best, &which);
    *phi = best;
    return which;
}

/* _first_root over the d->a, b, c of m neighbours: the neighbour's row, or -1 (phi = phi1) */
static int64_t first_root(deposit *d, int64_t m, double phi0, double phi1, double *phi) {
    int64_t rows = 0;
    for (int64_t i = 0; i < m; i++) {
        double a = d->a[i], b = d->b[i], c = d->c[i], h = sqrt(a * a + b * b);
        if (h > 0 && fabs(c) <= h) {  /* compacted in place: row `rows` <- i (rows <= i) */
            d->base[rows] = atan2(b, a), d->half[rows] = acos(c / h), d->row[rows] = i;
            rows++;
        }
    }
    *phi = phi1;
    if (!rows) return -1;
    int64_t k = nearest(d->base, d->half, rows, phi0, phi1, d->plus, d->minus, phi);
    return k >= 0 ? d->row[k] : -1;
}

/* --- the deposition (_Deposit) --- */
static void surface(const deposit *d, int64_t con, double r, int *is_plane, vec *a, double *b) {  /* _surface */
    if (con >= 0) {
        *is_plane = 0, *a = centre(d, con), *b = d->r[con] + r;
    } else {
        *is_plane = 1, *a = d->wall_m[-con - 1], *b = d->wall_q[-con - 1];
    }
}

static vec tangent_of(vec e1, vec e2, double phi0, double phi_end) {  /* _tangent */
    double direction = phi_end >= phi0 ? 1.0 : -1.0;
    double s = -sin(phi0), c = cos(phi0);
    return v3(direction * (s * e1.x + c * e2.x), direction * (s * e1.y + c * e2.y), direction * (s * e1.z + c * e2.z));
}

/* _circle: 0 where there is no path */
static int circle_of(const deposit *d, vec p, double r, const int64_t *contacts, int nc, circle *out) {
    if (nc == 1) {
        int pl;
        vec c;
        double R;
        surface(d, contacts[0], r, &pl, &c, &R);
        vec w = sub(p, c), u = v3(w.x, w.y, 0.0), e2;
        double nu = sqrt(dot(u, u));
        e2 = nu > 1e-15 * R ? v3(u.x / nu, u.y / nu, u.z / nu) : v3(1.0, 0.0, 0.0);
        out->c0 = c, out->rho = R, out->e1 = DOWN, out->e2 = e2;
        out->phi0 = atan2(dot(w, e2), axis_dot(DOWN, w)), out->phi_end = PI / 2;
        return 1;
    }
    int k1, k2;
    vec a1, a2, n, c0;
    double b1, b2, rho2;
    surface(d, contacts[0], r, &k1, &a1, &b1);
    surface(d, contacts[1], r, &k2, &a2, &b2);
    if (k1 && k2) return 0;
    if (k1) {
        int tk = k1; vec ta = a1; double tb = b1;
        k1 = k2, a1 = a2, b1 = b2, k2 = tk, a2 = ta, b2 = tb;
    }
    if (!k2) {  /* two spheres */
        vec dd = sub(a2, a1);
        double dist = sqrt(dot(dd, dd));
        n = v3(dd.x / dist, dd.y / dist, dd.z / dist);
        double a = (dist * dist + b1 * b1 - b2 * b2) / (2 * dist);
        c0 = v3(a1.x + a * n.x, a1.y + a * n.y, a1.z + a * n.z), rho2 = b1 * b1 - a * a;
    } else {  /* a sphere and a wall */
        n = a2;
        double s = axis_dot(n, a1) - b2;
        c0 = v3(a1.x - s * n.x, a1.y - s * n.y, a1.z - s * n.z), rho2 = b1 * b1 - s * s;
    }
    if (rho2 <= 0) return 0;
    double dn = axis_dot(DOWN, n);
    vec e1 = v3(DOWN.x - dn * n.x, DOWN.y - dn * n.y, DOWN.z - dn * n.z);
    double ne = sqrt(dot(e1, e1));
    if (ne < 1e-12) return 0;
    e1 = scaled_down(e1, ne);
    vec e2 = v3(n.y * e1.z - n.z * e1.y, n.z * e1.x - n.x * e1.z, n.x * e1.y - n.y * e1.x);
    vec w = sub(p, c0);
    out->c0 = c0, out->rho = sqrt(rho2), out->e1 = e1, out->e2 = e2;
    out->phi0 = atan2(dot(w, e2), dot(w, e1)), out->phi_end = 0.0;
    return 1;
}

static vec normal_of(const deposit *d, int64_t con, vec p, double r) {  /* _normal */
    int pl;
    vec a;
    double b;
    surface(d, con, r, &pl, &a, &b);
    if (pl) return a;
    vec v = sub(p, a);
    double nv = sqrt(dot(v, v));
    return v3(v.x / nv, v.y / nv, v.z / nv);
}

static int pushes(vec ni, vec nj, vec across) {  /* _pushes */
    double gii = ni.x * ni.x + ni.y * ni.y + ni.z * ni.z;
    double gjj = nj.x * nj.x + nj.y * nj.y + nj.z * nj.z;
    double gij = ni.x * nj.x + ni.y * nj.y + ni.z * nj.z;
    double ri = -(ni.x * across.x + ni.y * across.y + ni.z * across.z);
    double rj = -(nj.x * across.x + nj.y * across.y + nj.z * across.z);
    double det = gii * gjj - gij * gij;
    if (det > PARALLEL) {
        double li = (gjj * ri - gij * rj) / det, lj = (gii * rj - gij * ri) / det;
        return li >= -TOL && lj >= -TOL;
    }
    double l = (ri + rj) / (gii + gjj);
    return l >= -TOL;
}

/* _choose: the contacts it moves on next into chosen (returns how many, -1 if held) and, for a pair, its circle */
static int choose(const deposit *d, vec p, double r, const int64_t *contacts, int nc, int64_t *chosen, circle *path,
                  int *has_path) {
    vec normals[4];
    for (int k = 0; k < nc; k++) normals[k] = normal_of(d, contacts[k], p, r);
    /* options in order: the fall, rolls on one, rolls on two; kept: the first of the most contacts
       among those within 1e-12 of the steepest */
    double value[1 + 4 + 6];
    int kind[1 + 4 + 6], oi[1 + 4 + 6], oj[1 + 4 + 6];
    circle paths[1 + 4 + 6];
    int no = 0;
    int all_off = 1;
    for (int k = 0; k < nc; k++)
        if (!(axis_dot(DOWN, normals[k]) >= -TOL)) all_off = 0;
    if (all_off) value[no] = -1.0, kind[no] = 0, no++;
    for (int i = 0; i < nc; i++) {
        vec ni = normals[i];
        double gn = axis_dot(DOWN, ni);
        if (gn >= -TOL) continue;
        vec dd = v3(DOWN.x - gn * ni.x, DOWN.y - gn * ni.y, DOWN.z - gn * ni.z);
        double nd = sqrt(dot(dd, dd));
        if (!(nd > 1e-12)) continue;
        vec u = v3(dd.x / nd, dd.y / nd, dd.z / nd);
        int ok = 1;
        for (int k = 0; k < nc && ok; k++)
            if (k != i && !(dot(normals[k], u) >= -TOL)) ok = 0;
        if (ok) value[no] = dd.z / nd, kind[no] = 1, oi[no] = i, no++;
    }
    for (int i = 0; i < nc; i++)
        for (int j = i + 1; j < nc; j++) {
            int64_t pair[2] = {contacts[i], contacts[j]};
            circle c;
            if (!circle_of(d, p, r, pair, 2, &c)) continue;
            vec t = tangent_of(c.e1, c.e2, c.phi0, c.phi_end);
            double gt = axis_dot(DOWN, t);
            vec across = v3(DOWN.x - gt * t.x, DOWN.y - gt * t.y, DOWN.z - gt * t.z);
            int ok = 1;
            for (int k = 0; k < nc && ok; k++)
                if (k != i && k != j && !(dot(normals[k], t) >= -TOL)) ok = 0;
            if (ok && pushes(normals[i], normals[j], across))
                value[no] = t.z, kind[no] = 2, oi[no] = i, oj[no] = j, paths[no] = c, no++;
        }
    int any = 0;
    double steepest = 0.0;
    for (int k = 0; k < no; k++)
        if (value[k] < -TOL && (!any || value[k] < steepest)) steepest = value[k], any = 1;
    if (!any) return -1;
    int best = -1;
    for (int k = 0; k < no; k++)
        if (value[k] < -TOL && value[k] <= steepest + 1e-12 && (best < 0 || kind[k] > kind[best])) best = k;
    *has_path = 0;
    if (kind[best] == 1) chosen[0] = contacts[oi[best]];
    if (kind[best] == 2) chosen[0] = contacts[oi[best]], chosen[1] = contacts[oj[best]], *path = paths[best], *has_path = 1;
    return kind[best];
}

/* a move's result */
typedef struct {
    vec p;
    int64_t contacts[4];
    int nc, done;
    int64_t left[4];
    int nl;
} move;

static void fall(deposit *d, vec p, double r, const int64_t *left, int nl, move *out) {  /* _fall */
    int64_t n = near(d, p.x, p.y, 1);
    for (int k = 0; k < nl; k++) list_remove(d->nb, &n, left[k]);
    out->nc = 0, out->nl = 0;
    if (n) {
        double best = -INFINITY;
        int64_t kbest = 0;
        for (int64_t k = 0; k < n; k++) {
            int64_t j = d->nb[k];
            double cx = d->xyz[3 * j], cy = d->xyz[3 * j + 1], cz = d->xyz[3 * j + 2], R = d->r[j] + r;
            double dx = cx - p.x, dy = cy - p.y;
            double d2 = dx * dx + dy * dy;
            double zc = -INFINITY;
            if (d2 < R * R) {
                double s = R * R - d2;
                zc = cz + sqrt(s > 0.0 ? s : 0.0);
            }
            if (zc > p.z + 1e-9 * r) zc = -INFINITY;
            if (zc > best) best = zc, kbest = k;
        }
        if (best > r) {
            out->p = v3(p.x, p.y, best), out->contacts[0] = d->nb[kbest], out->nc = 1, out->done = 0;
            return;
        }
    }
    out->p = v3(p.x, p.y, r), out->done = 1;  /* on the plate */
}

static void roll(deposit *d, vec p, double r, const int64_t *contacts, int nc, move *out) {  /* _roll */
    int64_t chosen[2] = {0, 0};
    circle path;
    int has_path = 0;
    int m = choose(d, p, r, contacts, nc, chosen, &path, &has_path);
    out->p = p, out->nl = 0;
    if (m < 0) {  /* held: at rest */
        memcpy(out->contacts, contacts, (size_t)nc * sizeof *contacts), out->nc = nc, out->done = 1;
        return;
    }
    for (int k = 0; k < nc; k++) {
        int in = 0;
        for (int q = 0; q < m; q++) in |= chosen[q] == contacts[k];
        if (contacts[k] >= 0 && !in) out->left[out->nl++] = contacts[k];
    }
    int spheres = 0;
    for (int q = 0; q < m; q++) spheres += chosen[q] >= 0;
    out->done = 0;
    if (!spheres) {  /* a free fall (or along a wall): the spheres it left stay out of its way */
        out->nc = 0;
        return;
    }
    memcpy(out->contacts, chosen, (size_t)m * sizeof *chosen), out->nc = m, out->nl = 0;
    if (!has_path && !circle_of(d, p, r, chosen, m, &path)) {  /* no way down along the contacts: left where it is */
        out->done = 1;
        return;
    }
    vec tangent = tangent_of(path.e1, path.e2, path.phi0, path.phi_end);
    double rho = path.rho, phi0 = path.phi0;
    vec c0 = path.c0, e1 = path.e1, e2 = path.e2;
    int64_t n = near(d, c0.x, c0.y, 2);
    for (int q = 0; q < m; q++)
        if (chosen[q] >= 0) list_remove(d->nb, &n, chosen[q]);
    /* the planes it may meet: the walls it is not on, then the plate */
    int64_t planes[5];
    int np = 0;
    for (int64_t w = X0; w >= Y1; w--) {
        int on = 0;
        for (int q = 0; q < m; q++) on |= chosen[q] == w;
        if (!on) planes[np++] = w;
    }
    planes[np++] = PLATE;
    vec pm[5];
    double pq[5];
    for (int k = 0; k < np; k++) {
        if (planes[k] == PLATE) pm[k] = UP, pq[k] = r;
        else pm[k] = d->wall_m[-planes[k] - 1], pq[k] = d->wall_q[-planes[k] - 1];
    }
    int through = -1;
    for (int k = 0; k < np && through < 0; k++)
        if (axis_dot(pm[k], p) - pq[k] <= 1e-12 * r && axis_dot(pm[k], tangent) < 0) through = k;
    double best = path.phi_end;
    int64_t event = NOTHING;
    if (n) {
        int64_t first_into = -1;
        for (int64_t k = 0; k < n; k++) {
            int64_t j = d->nb[k];
            double rx = p.x - d->xyz[3 * j], ry = p.y - d->xyz[3 * j + 1], rz = p.z - d->xyz[3 * j + 2];
            double Rm = d->r[j] + r;
            if (sqrt(rx * rx + ry * ry + rz * rz) - Rm <= 1e-9 * r && rx * tangent.x + ry * tangent.y + rz * tangent.z < 0) {
                first_into = k;
                break;
            }
        }
        if (first_into >= 0) {  /* touching one already and heading into it: a contact now */
            out->contacts[out->nc++] = d->nb[first_into];
            return;
        }
        if (through < 0) {
            for (int64_t k = 0; k < n; k++) {
                int64_t j = d->nb[k];
                double wx = c0.x - d->xyz[3 * j], wy = c0.y - d->xyz[3 * j + 1], wz = c0.z - d->xyz[3 * j + 2];
                double Rm = d->r[j] + r;
                d->a[k] = 2 * rho * (wx * e1.x + wy * e1.y + wz * e1.z);
                d->b[k] = 2 * rho * (wx * e2.x + wy * e2.y + wz * e2.z);
                d->c[k] = Rm * Rm - rho * rho - (wx * wx + wy * wy + wz * wz);
            }
            double phi;
            int64_t k = first_root(d, n, phi0, best, &phi);
            if (k >= 0) best = phi, event = d->nb[k];
        }
    }
    if (through >= 0) {
        best = phi0, event = planes[through];
    } else {  /* _first_plane_root: each plane in turn, against the best so far */
        double reach = rho * (1 + 1e-12);
        for (int k = 0; k < np; k++) {
            double a = rho * axis_dot(pm[k], e1), b = rho * axis_dot(pm[k], e2), c = pq[k] - axis_dot(pm[k], c0);
            if (!(fabs(c) <= reach)) continue;
            double h = sqrt(a * a + b * b);
            if (!(h > 0 && fabs(c) <= h)) continue;
            double base = atan2(b, a), half = acos(c / h), plus, minus, phi;
            if (nearest(&base, &half, 1, phi0, best, &plus, &minus, &phi) >= 0) best = phi, event = planes[k];
        }
    }
    double cb = cos(best), sb = sin(best);
    out->p = v3(c0.x + rho * (cb * e1.x + sb * e2.x), c0.y + rho * (cb * e1.y + sb * e2.y),
                c0.z + rho * (cb * e1.z + sb * e2.z));
    if (event == NOTHING) {
        if (m == 1) out->nc = 0, out->left[0] = chosen[0], out->nl = 1;  /* over the equator: it falls again */
        return;  /* else the bottom of the groove: held, or rolls on one (next move) */
    }
    if (event == PLATE) {
        out->p.z = r, out->done = 1;
        return;
    }
    out->contacts[out->nc++] = event;
}

/* _Deposit.drop: sphere i of radius r dropped at (x, y) and placed where its moves end; 1 if they ended
   (at rest), 0 if not after MAX_MOVES (placed where it got to: the caller drops it again), -1 if out of
   memory */
static int drop(deposit *d, int64_t i, double r, double x, double y) {
    double L = d->L, W = d->W;
    d->wall_m[0] = v3(1.0, 0.0, 0.0), d->wall_q[0] = r;
    d->wall_m[1] = v3(-1.0, -0.0, -0.0), d->wall_q[1] = r - L;
    d->wall_m[2] = v3(0.0, 1.0, 0.0), d->wall_q[2] = r;
    d->wall_m[3] = v3(-0.0, -1.0, -0.0), d->wall_q[3] = r - W;
    move mv;
    mv.p = v3(x, y, d->top + 2.0 * r), mv.nc = 0, mv.nl = 0, mv.done = 0;
    int64_t left[4];
    int nl = 0;
    for (int step = 0; step < MAX_MOVES; step++) {
        if (!mv.nc) {
            fall(d, mv.p, r, left, nl, &mv);
        } else {
            int64_t contacts[4];
            int nc = mv.nc;
            memcpy(contacts, mv.contacts, sizeof contacts);
            roll(d, mv.p, r, contacts, nc, &mv);
            memcpy(left, mv.left, sizeof left), nl = mv.nl;
        }
        if (mv.done) break;
    }
    /* round-off of the last move must not leave a centre outside the walls */
    vec p = mv.p;
    if (r > p.x) p.x = r;
    if (L - r < p.x) p.x = L - r;
    if (r > p.y) p.y = r;
    if (W - r < p.y) p.y = W - r;
    if (r > p.z) p.z = r;
    if (add(d, i, p.x, p.y, p.z, r)) return -1;
    if (p.z + r > d->top) d->top = p.z + r;
    return mv.done;
}

void slswf_deposit_free(void *h) {
    deposit *d = h;
    if (!d) return;
    if (d->cols)
        for (int64_t k = 0; k < d->nx * d->ny; k++) free(d->cols[k].ids);
    free(d->cols), free(d->xyz), free(d->r), free(d->nb), free(d->row);
    free(d->a), free(d->b), free(d->c), free(d->base), free(d->half), free(d->plus), free(d->minus);
    free(d);
}

/* A deposition of n spheres on a bed of length L and width W, in columns of side `cell` (nx by ny);
   NULL if out of memory. */
void *slswf_deposit_new(double L, double W, double cell, int64_t nx, int64_t ny, int64_t n) {
    deposit *d = calloc(1, sizeof *d);
    if (!d) return NULL;
    size_t m = (size_t)(n > 0 ? n : 1);
    d->L = L, d->W = W, d->cell = cell, d->nx = nx, d->ny = ny, d->n = n, d->top = 0.0;
    d->cols = calloc((size_t)(nx * ny), sizeof *d->cols);
    d->xyz = calloc(3 * m, sizeof(double)), d->r = calloc(m, sizeof(double));
    d->nb = malloc(m * sizeof(int64_t)), d->row = malloc(m * sizeof(int64_t));
    d->a = malloc(m * sizeof(double)), d->b = malloc(m * sizeof(double)), d->c = malloc(m * sizeof(double));
    d->base = malloc(m * sizeof(double)), d->half = malloc(m * sizeof(double));
    d->plus = malloc(m * sizeof(double)), d->minus = malloc(m * sizeof(double));
    if (!d->cols || !d->xyz || !d->r || !d->nb || !d->row || !d->a || !d->b || !d->c || !d->base || !d->half ||
        !d->plus || !d->minus) {
        slswf_deposit_free(d);
        return NULL;
    }
    return d;
}

/* the spheres 0..nb-1 there already (a settled bed: they may overlap), each in the column of its centre
   clipped to the bed; 0, or -1 if out of memory */
int64_t slswf_deposit_base(void *h, int64_t nb, const double *xyz, const double *r) {
    deposit *d = h;
    for (int64_t j = 0; j < nb; j++) {
        double x = xyz[3 * j], y = xyz[3 * j + 1], z = xyz[3 * j + 2];
        double cx = x, cy = y;
        if (0.0 > cx) cx = 0.0;
        if (d->L < cx) cx = d->L;
        if (0.0 > cy) cy = 0.0;
        if (d->W < cy) cy = d->W;
        if (add(d, j, cx, cy, z, r[j])) return -1;
        set_centre(d, j, x, y, z, r[j]);
        if (z + r[j] > d->top) d->top = z + r[j];
    }
    return 0;
}

/* spheres first..first+m-1 of radii r dropped in turn at the points xy (m x 2); done[k] = 1 where
   sphere first+k came to rest; 0, or -1 if out of memory */
int64_t slswf_deposit_drop(void *h, int64_t first, int64_t m, const double *r, const double *xy, int64_t *done) {
    for (int64_t k = 0; k < m; k++) {
        int ok = drop(h, first + k, r[k], xy[2 * k], xy[2 * k + 1]);
        if (ok < 0) return -1;
        done[k] = ok;
    }
    return 0;
}

/* sphere i taken out of its column (it is dropped again) */
void slswf_deposit_remove(void *h, int64_t i) {
    deposit *d = h;
    column *c = &d->cols[cell_of(d, d->xyz[3 * i], d->xyz[3 * i + 1])];
    list_remove(c->ids, &c->n, i);
}

/* the centres of the n spheres (n x 3) */
void slswf_deposit_centres(void *h, double *out) {
    deposit *d = h;
    memcpy(out, d->xyz, (size_t)(3 * d->n) * sizeof(double));
}
