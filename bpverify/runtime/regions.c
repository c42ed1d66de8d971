/* The lidar regions' inner loops (regions.py): which centres a scan clears, and the dilation.

   Arrays of d = 2 axes come padded to 3 (a leading axis of length 1, offsets 0 along it), points keep
   their d coordinates. Built with -ffp-contract=off.

   `blocked` is regions.blocked_cells for one grid point: the same doubles in the same operations (sums in
   the axes' order, no fused multiply-add), so the same answer, but for the bearing and the elevation,
   which come from atan2 (and hypot), functions numpy may compute a few ulps apart from the C library.
   They only pick the rays tested, by rounding (the nearest azimuth) and by comparison (the scan lines
   below), so a point whose bearing is more than `tie` ray widths from a half-width and whose elevation is
   more than `tie` rad from every line gets the same rays from both; a point within them is undecided (2)
   and left to numpy. Before all that, a cheap necessary test: a blocked point lies within
   `limit + 2 (radius - half)` of the origin for one of its rays (along the ray short of `limit + radius -
   half`, across it within `radius - half`); `reach2` holds, per bin of a pseudo-angle (the "diamond
   angle", monotone in the bearing), the square of the longest such limit plus two radii among the rays
   any point of the bin may test, and a point beyond it is free.

   A centre is cleared when every grid point of its ball (`ball`'s offsets) is in the grid and blocked: a
   conjunction, so the order of the tests (the ball's farthest point away from the origin first, then the
   rest, the rim first) and stopping at the first free one change nothing; a centre with an undecided
   point and no free one is returned undecided. Each grid point is tested once per call (`memo`). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define SEGMENT 64  /* cells along the last axis that `bp_clear` rules out at once, */
#define PIECE 8  /* and then */

typedef struct {
    int64_t d, n_az, n_lines, n_bins;
    const double *origin, *units, *lines, *limit, *reach2;
    double radius, half, width, tie;
} scan_t;

static int64_t bin_of(double x, double y, int64_t n_bins) {
    double p;
    if (y >= 0.0)
        p = x >= 0.0 ? y / (x + y) : 1.0 + (-x) / (y - x);
    else
        p = x < 0.0 ? 2.0 + (-y) / (-x - y) : 3.0 + x / (x - y);
    int64_t b = (int64_t)(p * (double)n_bins / 4.0);
    return b < 0 ? 0 : (b >= n_bins ? n_bins - 1 : b);
}

/* 0 free, 1 blocked, 2 undecided */
static int blocked(const scan_t *s, const double *p) {
    const int64_t d = s->d;
    double q[3] = {0.0, 0.0, 0.0}, qq;
    for (int64_t k = 0; k < d; k++)
        q[k] = p[k] - s->origin[k];
    qq = q[0] * q[0];
    for (int64_t k = 1; k < d; k++)
        qq = qq + q[k] * q[k];
    if (q[0] != 0.0 || q[1] != 0.0) {
        if (!(qq < s->reach2[bin_of(q[0], q[1], s->n_bins)]))
            return 0;
    }
    double x = atan2(q[1], q[0]) / s->width;
    if (fabs(x - floor(x) - 0.5) <= s->tie)
        return 2;
    int64_t i0 = (int64_t)rint(x);
    int64_t rows[3] = {0, 0, 0}, n_rows = 1;
    if (d == 3) {
        double el = atan2(q[2], hypot(q[0], q[1]));
        int64_t j0 = 0;
        for (int64_t j = 0; j < s->n_lines; j++) {
            if (fabs(el - s->lines[j]) <= s->tie)
                return 2;
            j0 += s->lines[j] < el;
        }
        for (int64_t k = 0; k < 3; k++) {
            int64_t j = j0 - 1 + k;
            rows[k] = j < 0 ? 0 : (j > s->n_lines - 1 ? s->n_lines - 1 : j);
        }
        n_rows = 3;
    }
    const double r = s->radius, h = s->half;
    for (int64_t a = 0; a < n_rows; a++) {
        for (int64_t b = -1; b <= 1; b++) {
            int64_t az = ((i0 + b) % s->n_az + s->n_az) % s->n_az;
            int64_t ray = rows[a] * s->n_az + az;
            double lim = s->limit[ray];
            if (!isfinite(lim))
                continue;
            const double *u = s->units + ray * d;
            double along = q[0] * u[0];
            for (int64_t k = 1; k < d; k++)
                along = along + q[k] * u[k];
            double v = qq - along * along;
            double perp = sqrt(v > 0.0 ? v : 0.0) + h;
            double w = r * r - perp * perp;
            double entry = along + h - sqrt(w > 0.0 ? w : 0.0);
            if (along - h > r && perp < r && entry < lim)
                return 1;
        }
    }
    return 0;
}

/* `reach2` per bin (n_bins): the square of the longest limit `top` (per azimuth, -inf where none) among the
   bin's azimuths (`rays`, k a bin) plus two radii, -1 where that is not positive. */
void bp_reach2(int64_t n_bins, int64_t k, const int64_t *rays, const double *top, double radius, double *reach2) {
    for (int64_t b = 0; b < n_bins; b++) {
        double t = -INFINITY;
        for (int64_t i = 0; i < k; i++)
            t = top[rays[b * k + i]] > t ? top[rays[b * k + i]] : t;
        t += 2.0 * radius;
        reach2[b] = t > 0.0 ? t * t : -1.0;
    }
}

/* Whether no grid point (i, j, k), k in [k0, k1), can pass `blocked`'s first test (in 2D i is 0): the points
   lie along the last axis, so their bearings (in 2D) lie between the ends' (the way round that does not pass
   the origin) and their distances to the origin are at least the segment's; none passes when even the
   longest reach over the ends' bins and those between (one more each way, for rounding) is shorter. */
static int out_of_reach(const scan_t *s, double step, int64_t i, int64_t j, int64_t k0, int64_t k1) {
    const double *o = s->origin;
    double z0 = ((double)k0 + 0.5) * step - o[s->d - 1], z1 = ((double)k1 - 0.5) * step - o[s->d - 1];
    double gap = z0 > 0.0 ? z0 : (z1 < 0.0 ? -z1 : 0.0);
    double x, y0, y1, near2;
    if (s->d == 3) {
        x = ((double)i + 0.5) * step - o[0];
        y0 = y1 = ((double)j + 0.5) * step - o[1];
        near2 = x * x + y0 * y0 + gap * gap;
    } else {
        x = ((double)j + 0.5) * step - o[0];
        y0 = z0;
        y1 = z1;
        near2 = x * x + gap * gap;
    }
    if (x == 0.0 && y0 <= 0.0 && y1 >= 0.0)
        return 0;  /* through the origin (in 3D: over or under it) */
    int64_t b0 = bin_of(x, y0, s->n_bins), b1 = bin_of(x, y1, s->n_bins);
    if (x > 0.0 && y0 < 0.0 && y1 >= 0.0)
        b1 += s->n_bins;  /* across the bearing 0 */
    else if (b1 < b0) {
        int64_t t = b0;
        b0 = b1;
        b1 = t;
    }
    if (b1 - b0 > 64)
        return 0;  /* near the origin: not worth it */
    for (int64_t b = b0 - 1; b <= b1 + 1; b++)
        if (near2 < s->reach2[b < 0 ? b + s->n_bins : (b >= s->n_bins ? b - s->n_bins : b)])
            return 0;
    return 1;
}

/* Grid point c (+ offset `off`): 0 free or beyond the grid, 1 blocked, 2 undecided; once per point (`memo`
   over the window [lo, hi) grown by m, of shape ms: 0 untested, else 1 + the answer). */
static int probe(const scan_t *s, double step, const int64_t *sh, const int64_t *lo, const int64_t *m,
                 const int64_t *ms, uint8_t *memo, const int64_t *c, const int64_t *off) {
    int64_t g[3], at = 0;
    for (int a = 0; a < 3; a++) {
        g[a] = c[a] + (off == NULL ? 0 : off[a]);
        if (g[a] < 0 || g[a] >= sh[a])
            return 0;
        at = at * ms[a] + (g[a] - lo[a] + m[a]);
    }
    if (!memo[at]) {
        double p[3];
        for (int64_t a = 0; a < s->d; a++)
            p[a] = ((double)g[3 - s->d + a] + 0.5) * step;
        memo[at] = (uint8_t)(1 + blocked(s, p));
    }
    return memo[at] - 1;
}

/* The centres of `cells` (the region's grid) in a window that the scan clears: their flat indices in
   out[0..n) (n returned), the undecided ones in out[size..size + geo[12]) (size: the window's cells).
   `geo`: the grid's shape, the window's corners lo and hi, the ball's extent m (3 each). `ball` (n_ball, 3)
   the offsets, `memo` zeros over the window grown by m. */
int64_t bp_clear(int64_t d, int64_t n_az, int64_t n_lines, int64_t n_bins, const double *origin,
                 const double *units, const double *lines, const double *limit, const double *reach2, double radius,
                 double half, double width, double tie, double step, const uint8_t *cells, int64_t *geo,
                 const int64_t *ball, int64_t n_ball, uint8_t *memo, int64_t *out) {
    const scan_t s = {d, n_az, n_lines, n_bins, origin, units, lines, limit, reach2, radius, half, width, tie};
    const int64_t *sh = geo, *lo = geo + 3, *hi = geo + 6, *m = geo + 9;
    const int64_t size = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]), lead = 3 - d;
    int64_t ms[3];
    for (int k = 0; k < 3; k++)
        ms[k] = hi[k] - lo[k] + 2 * m[k];
    int64_t n = 0, no = 0;
    for (int64_t i = lo[0]; i < hi[0]; i++)
        for (int64_t j = lo[1]; j < hi[1]; j++) {
            const uint8_t *row = cells + (i * sh[1] + j) * sh[2];
            for (int64_t k0 = lo[2]; k0 < hi[2]; k0 += SEGMENT) {
              const int64_t k1 = k0 + SEGMENT < hi[2] ? k0 + SEGMENT : hi[2];
              if (!memchr(row + k0, 1, (size_t)(k1 - k0)) || (k1 - k0 > PIECE && out_of_reach(&s, step, i, j, k0, k1)))
                  continue;
              for (int64_t f0 = k0; f0 < k1; f0 += PIECE) {
              const int64_t f1 = f0 + PIECE < k1 ? f0 + PIECE : k1;
              if (!memchr(row + f0, 1, (size_t)(f1 - f0)) || out_of_reach(&s, step, i, j, f0, f1))
                  continue;
              for (int64_t k = f0; k < f1; k++) {
                if (!row[k])
                    continue;
                const int64_t c[3] = {i, j, k};
                int verdict = probe(&s, step, sh, lo, m, ms, memo, c, NULL);
                if (verdict == 0)
                    continue;
                double rel[3];
                for (int64_t a = 0; a < d; a++)
                    rel[a] = ((double)c[lead + a] + 0.5) * step - origin[a];
                int64_t far = 0;  /* the ball's farthest offset away from the origin: the likeliest free */
                double best = -INFINITY;
                for (int64_t o = 0; o < n_ball; o++) {
                    double dot = 0.0;
                    for (int64_t a = 0; a < d; a++)
                        dot += (double)ball[3 * o + lead + a] * rel[a];
                    if (dot > best) {
                        best = dot;
                        far = o;
                    }
                }
                for (int64_t t = -1; t < n_ball && verdict; t++) {  /* the far offset, then the ball in order */
                    if (t == far)
                        continue;
                    int v = probe(&s, step, sh, lo, m, ms, memo, c, ball + 3 * (t < 0 ? far : t));
                    verdict = v == 0 ? 0 : (v == 2 ? 2 : verdict);
                }
                const int64_t flat = (i * sh[1] + j) * sh[2] + k;
                if (verdict == 1)
                    out[n++] = flat;
                else if (verdict == 2)
                    out[size + no++] = flat;
              }
              }
            }
        }
    geo[12] = no;
    return n;
}

/* `sub` (shape n0, n1, n2) dilated by the offsets: for key q, (keys[2q], keys[2q + 1]) along the first two
   axes and every offset within widths[q] along the last; into `out` (zeros), within the box. Each row's runs
   of set cells are widened and copied to the rows the keys shift them to. */
void bp_dilate(int64_t n0, int64_t n1, int64_t n2, const uint8_t *sub, int64_t n_keys, const int64_t *keys,
               const int64_t *widths, uint8_t *out) {
    for (int64_t i = 0; i < n0; i++)
        for (int64_t j = 0; j < n1; j++) {
            const uint8_t *row = sub + (i * n1 + j) * n2;
            int64_t x = 0;
            while (x < n2) {
                const uint8_t *on = memchr(row + x, 1, (size_t)(n2 - x));
                if (on == NULL)
                    break;
                int64_t x0 = on - row;
                const uint8_t *off = memchr(on, 0, (size_t)(n2 - x0));
                int64_t x1 = off == NULL ? n2 : off - row;
                for (int64_t q = 0; q < n_keys; q++) {
                    int64_t ti = i + keys[2 * q], tj = j + keys[2 * q + 1];
                    if (ti < 0 || ti >= n0 || tj < 0 || tj >= n1)
                        continue;
                    int64_t a = x0 - widths[q], b = x1 + widths[q];
                    a = a < 0 ? 0 : a;
                    b = b > n2 ? n2 : b;
                    memset(out + (ti * n1 + tj) * n2 + a, 1, (size_t)(b - a));
                }
                x = x1;
            }
        }
}
