/* The lidar's ray cast through the occupancy grid (sensors._cast_grid): the crossings in one loop.

   The same operations on the same doubles as the arrays, in the same order, and no fused multiply-add
   (built with -ffp-contract=off), so the ranges are the arrays', bit for bit (sensors._native checks it
   when it loads). For ray i, axis a and crossing k (the arrays are laid out (n, nd, K)): cross = t0 +
   steps, the cell entered is found just past it, at min(cross, max_range) + nudge, along each other axis m
   as floor(past * scaled[m] + base[m]), along a by `entered`, clipped into the padded grid; hit[i] is the
   least cross whose cell is blocked, inf if none.

   What it skips changes nothing: the crossings of one axis come in increasing order, so the loop stops at
   the first one not below the best hit so far or below max_range (every hit at max_range or beyond is
   none), or entering the free border along a as it leaves the grid (the rest lie beyond it). Truncation is floor for the indices
   the clip keeps (those >= 0), and the clip sends every negative one to 0 either way. */
#include <math.h>
#include <stdint.h>

void bp_cast_grid(int64_t n, int64_t nd, int64_t K, const double *t0, const double *steps,
                  const double *entered, const double *scaled, const double *base, const double *first,
                  const double *top, const double *strides, const uint8_t *grid, double max_range,
                  double nudge, double *hit) {
    for (int64_t i = 0; i < n; i++) {
        double best = INFINITY;
        for (int64_t a = 0; a < nd; a++) {
            const double start = t0[i * nd + a];
            const double *st = steps + (i * nd + a) * K, *en = entered + (i * nd + a) * K;
            for (int64_t k = 0; k < K; k++) {
                double cross = start + st[k];
                if (!(cross < best && cross < max_range))
                    break;
                double own = first[a] + 1.0 + en[k];
                if (en[k] > 0.0 ? own > top[a] - 1.0 : own < 1.0)
                    break;
                if (own < 1.0 || own > top[a] - 1.0)
                    continue;  /* not in the grid yet: from an origin outside it */
                double past = cross + nudge;
                int64_t flat = (int64_t)own * (int64_t)strides[a];
                for (int64_t m = 0; m < nd; m++) {
                    if (m == a)
                        continue;
                    double idx = past * scaled[m * n + i];
                    idx += base[m];
                    int64_t cell = idx > 0.0 ? (int64_t)idx : 0;
                    cell = cell > (int64_t)top[m] ? (int64_t)top[m] : cell;
                    flat += cell * (int64_t)strides[m];
                }
                if (grid[flat])
                    best = cross;
            }
        }
        hit[i] = best;
    }
}
