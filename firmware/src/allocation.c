/* Feedback linearisation (Sec 5.1, 1.4), mirrors magman/allocation.py.
 *
 *   minimise   J(w) = ||G w - F||^2 + lam ||w||^2     subject to 0 <= w_k <= ub_k
 *
 * solved by the same primal active-set method (Nocedal & Wright, Alg. 16.3) with
 * the push-through form: on a free set S with the upper set U fixed,
 *   (lam I + G_S G_S^T) y = r,  r = F - G_U ub_U,  w_S = G_S^T y          (m x m)
 * and KKT  w_k = clip(G_k . y, 0, ub_k).
 *
 * Numerical differences, float32's (eps = 1.2e-7; the Python runs in double):
 * the minimiser on a working set with fewer free coils than rows is solved in
 * the primal (|S| x |S|) form, since the dual matrix is then rank deficient
 * plus lam (see solve_free); there the bound multipliers come from the
 * residual, G_k . y = -G_k . e / lam (an identity at a full step).  The sign
 * tests' tolerance uses the computed |M^-1| instead of the worst-case 1/lam,
 * which in float32 would hide violations up to 40 % of |G_k| |y|. */
#include <float.h>
#include <math.h>

#include "magman_fw.h"

/* Solve A x = b in place for SPD A (n x n) in ws->M by Cholesky; b in ws->r, x in ws->y.
 * A diagonal pivot that rounding made non-positive is replaced by sqrt(lam),
 * the smallest it can be in exact arithmetic. */
static void cholesky_solve(mm_alloc_ws_t *ws, int n, float lam, const float rhs[])
{
    for (int j = 0; j < n; ++j) {
        float d = ws->M[j][j];
        for (int p = 0; p < j; ++p)
            d -= ws->M[j][p] * ws->M[j][p];
        d = d > 0.0f ? sqrtf(d) : sqrtf(lam);
        ws->M[j][j] = d;
        for (int i = j + 1; i < n; ++i) {
            float v = ws->M[i][j];
            for (int p = 0; p < j; ++p)
                v -= ws->M[i][p] * ws->M[j][p];
            ws->M[i][j] = v / d;
        }
    }
    for (int i = 0; i < n; ++i) {
        float v = rhs[i];
        for (int p = 0; p < i; ++p)
            v -= ws->M[i][p] * ws->y[p];
        ws->y[i] = v / ws->M[i][i];
    }
    for (int i = n - 1; i >= 0; --i) {
        float v = ws->y[i];
        for (int p = i + 1; p < n; ++p)
            v -= ws->M[p][i] * ws->y[p];
        ws->y[i] = v / ws->M[i][i];
    }
}

/* r = F - G_U ub_U and the free coils (in index order) from the status, once
 * per attempt; the iterations then update both as coils change status (one per
 * iteration), instead of rescanning all K coils. */
static void working_set(mm_alloc_ws_t *ws, int m, int K)
{
    int n_free = 0;
    for (int i = 0; i < m; ++i)
        ws->r[i] = ws->F[i];
    for (int k = 0; k < K; ++k) {
        const int s = ws->status[k];
        if (s == MM_UP) {
            for (int i = 0; i < m; ++i)
                ws->r[i] -= ws->G[i][k] * ws->ub[k];
        } else if (s == MM_FREE) {
            ws->free_idx[n_free++] = (int8_t)k;
        }
    }
    ws->n_free = n_free;
}

/* A free coil hits a bound (to = MM_LOW or MM_UP). */
static void fix_coil(mm_alloc_ws_t *ws, int m, int k, int8_t to)
{
    int a = 0;
    while (ws->free_idx[a] != k)
        ++a;
    for (--ws->n_free; a < ws->n_free; ++a)
        ws->free_idx[a] = ws->free_idx[a + 1];
    ws->status[k] = to;
    ws->w[k] = to == MM_LOW ? 0.0f : ws->ub[k];
    if (to == MM_UP)
        for (int i = 0; i < m; ++i)
            ws->r[i] -= ws->G[i][k] * ws->ub[k];
}

/* A fixed coil becomes free. */
static void free_coil(mm_alloc_ws_t *ws, int m, int k)
{
    if (ws->status[k] == MM_UP)
        for (int i = 0; i < m; ++i)
            ws->r[i] += ws->G[i][k] * ws->ub[k];
    ws->status[k] = MM_FREE;
    int a = ws->n_free++;
    while (a > 0 && ws->free_idx[a - 1] > k) {
        ws->free_idx[a] = ws->free_idx[a - 1];
        --a;
    }
    ws->free_idx[a] = (int8_t)k;
}

/* The minimiser on the working set into ws->wstar for the free coils (_dual_solve):
 * w_S = (G_S^T G_S + lam I)^-1 G_S^T r = G_S^T (lam I + G_S G_S^T)^-1 r,
 * r = F - G_U ub_U.  The two sides are equal (push-through identity); in
 * float32 the side whose matrix has no eigenvalue lam is taken: with |S| < m
 * free coils G_S G_S^T is rank deficient, cond(lam I + G_S G_S^T) ~ |G|^2/lam
 * ~ 1e5, and the Cholesky error eps cond |y| (|y| ~ |r|/lam) reaches w_S at the
 * per-cent level (seen: 4 % on one coil); the primal (|S| x |S|) matrix then has
 * the problem's own conditioning sigma_max^2/sigma_min^2 of G_S.  With |S| >= m
 * the dual (m x m) is used, as in the Python.  The working set comes
 * maintained (working_set, fix_coil, free_coil): r and the free coils in index
 * order.  Returns 1 for the dual form (y valid), 0 for the primal. */
static int solve_free(mm_alloc_ws_t *ws, int m, float lam)
{
    const int n_free = ws->n_free;
    if (n_free < m) {
        /* primal: (G_S^T G_S + lam I) w_S = G_S^T r; r is reused as the right side */
        float rhs[MM_MAX_ROWS] = {0.0f};
        for (int a = 0; a < n_free; ++a) {
            const int ka = ws->free_idx[a];
            float v = 0.0f;
            for (int i = 0; i < m; ++i)
                v += ws->G[i][ka] * ws->r[i];
            rhs[a] = v;
            for (int b = 0; b <= a; ++b) {
                const int kb = ws->free_idx[b];
                float h = a == b ? lam : 0.0f;
                for (int i = 0; i < m; ++i)
                    h += ws->G[i][ka] * ws->G[i][kb];
                ws->M[a][b] = h;
            }
        }
        cholesky_solve(ws, n_free, lam, rhs);
        for (int a = 0; a < n_free; ++a)
            ws->wstar[ws->free_idx[a]] = ws->y[a];
        return 0;
    }
    /* dual: (lam I + G_S G_S^T) y = r, w_S = G_S^T y */
    if (m == 2) {
        /* one ball: the 2 x 2 case written out (the same Cholesky, in registers) */
        float m00 = lam, m10 = 0.0f, m11 = lam;
        const float *g0 = ws->G[0], *g1 = ws->G[1];
        for (int a = 0; a < n_free; ++a) {
            const int k = ws->free_idx[a];
            m00 += g0[k] * g0[k];
            m10 += g1[k] * g0[k];
            m11 += g1[k] * g1[k];
        }
        ws->m_norm2 = m00 * m00 + 2.0f * m10 * m10 + m11 * m11;
        ws->r_norm2 = ws->r[0] * ws->r[0] + ws->r[1] * ws->r[1];
        float l00 = m00 > 0.0f ? sqrtf(m00) : sqrtf(lam);
        const float l10 = m10 / l00;
        float d = m11 - l10 * l10;
        const float l11 = d > 0.0f ? sqrtf(d) : sqrtf(lam);
        const float z0 = ws->r[0] / l00;
        const float z1 = (ws->r[1] - l10 * z0) / l11;
        const float y1 = z1 / l11;
        const float y0 = (z0 - l10 * y1) / l00;
        ws->M[0][0] = l00;
        ws->M[1][0] = l10;
        ws->M[1][1] = l11;
        ws->y[0] = y0;
        ws->y[1] = y1;
        for (int a = 0; a < n_free; ++a) {
            const int k = ws->free_idx[a];
            ws->wstar[k] = g0[k] * y0 + g1[k] * y1;
        }
        return 1;
    }
    for (int i = 0; i < m; ++i) {
        for (int j = 0; j <= i; ++j)
            ws->M[i][j] = i == j ? lam : 0.0f;
    }
    for (int a = 0; a < n_free; ++a) {
        const int k = ws->free_idx[a];
        for (int i = 0; i < m; ++i) {
            const float gi = ws->G[i][k];
            for (int j = 0; j <= i; ++j)
                ws->M[i][j] += gi * ws->G[j][k];
        }
    }
    /* |M|_F and |r| for the error bound (dual_error_scale), before M is factored */
    float mf = 0.0f, nr = 0.0f;
    for (int i = 0; i < m; ++i) {
        nr += ws->r[i] * ws->r[i];
        for (int j = 0; j <= i; ++j)
            mf += (i != j ? 2.0f : 1.0f) * ws->M[i][j] * ws->M[i][j];
    }
    ws->m_norm2 = mf;
    ws->r_norm2 = nr;
    cholesky_solve(ws, m, lam, ws->r);
    for (int a = 0; a < n_free; ++a) {
        const int k = ws->free_idx[a];
        float v = 0.0f;
        for (int i = 0; i < m; ++i)
            v += ws->G[i][k] * ws->y[i];
        ws->wstar[k] = v;
    }
    return 1;
}

/* The error bound of the last dual solve, needed only at a full step: the
 * backward error (M + dM) y = r + dr, |dM| <= c eps |M|, |dr| <= c eps |r|,
 * gives |dy| <= c eps |M^-1| (|M| |y| + |r|); |M^-1|_2 <= |L^-1|_F^2 with L^-1
 * by forward substitution on the factor (the Python's bound, with its 1/lam
 * replaced by the computed |M^-1|). */
static float dual_error_scale(mm_alloc_ws_t *ws, int m)
{
    if (m == 2) {
        const float l00 = ws->M[0][0], l10 = ws->M[1][0], l11 = ws->M[1][1];
        const float i00 = 1.0f / l00, i11 = 1.0f / l11, i10 = -l10 * i00 * i11;
        const float linv2 = i00 * i00 + i10 * i10 + i11 * i11;
        const float ny2 = ws->y[0] * ws->y[0] + ws->y[1] * ws->y[1];
        return linv2 * (sqrtf(ws->m_norm2) * sqrtf(ny2) + sqrtf(ws->r_norm2));
    }
    float linv = 0.0f;
    for (int j = 0; j < m; ++j) {
        float x[MM_MAX_ROWS];
        for (int i = j; i < m; ++i) {
            float v = i == j ? 1.0f : 0.0f;
            for (int p = j; p < i; ++p)
                v -= ws->M[i][p] * x[p];
            x[i] = v / ws->M[i][i];
            linv += x[i] * x[i];
        }
    }
    float ny = 0.0f;
    for (int i = 0; i < m; ++i)
        ny += ws->y[i] * ws->y[i];
    return linv * (sqrtf(ws->m_norm2) * sqrtf(ny) + sqrtf(ws->r_norm2));
}

/* e = G w - F into ws->e; returns |(|G| |w| + |F|)|_2, the scale of e's rounding error. */
static float residual(mm_alloc_ws_t *ws, int m, int K)
{
    float s2 = 0.0f;
    for (int i = 0; i < m; ++i) {
        float v = -ws->F[i];
        float a = fabsf(ws->F[i]);
        for (int k = 0; k < K; ++k) {
            const float t = ws->G[i][k] * ws->w[k];
            v += t;
            a += fabsf(t);
        }
        ws->e[i] = v;
        s2 += a * a;
    }
    return sqrtf(s2);
}

/* Primal active-set iterations from a feasible (w, status) (_active_set). */
static int active_set(mm_alloc_ws_t *ws, int m, int K, float lam, int max_iter, int *converged)
{
    int it = 0;
    working_set(ws, m, K);
    while (it < max_iter) {
        ++it;
        const int dual = solve_free(ws, m, lam);
        const int n_free = ws->n_free;
        float alpha = 1.0f;
        int block = -1;
        int8_t block_to = MM_LOW;
        for (int a = 0; a < n_free; ++a) {
            const int k = ws->free_idx[a];
            const float p = ws->wstar[k] - ws->w[k];
            if (p < 0.0f) {
                const float t = ws->w[k] / (-p);
                if (t < alpha) {
                    alpha = t;
                    block = k;
                    block_to = MM_LOW;
                }
            } else if (p > 0.0f) {
                const float t = (ws->ub[k] - ws->w[k]) / p;
                if (t < alpha) {
                    alpha = t;
                    block = k;
                    block_to = MM_UP;
                }
            }
        }
        if (block >= 0) {
            /* Blocked: move to the first bound hit and fix that coil there. */
            for (int a = 0; a < n_free; ++a) {
                const int k = ws->free_idx[a];
                const float wk = ws->w[k] + alpha * (ws->wstar[k] - ws->w[k]);
                ws->w[k] = mm_clamp(wk, 0.0f, ws->ub[k]);
            }
            fix_coil(ws, m, block, block_to);
            continue;
        }
        for (int a = 0; a < n_free; ++a)
            ws->w[ws->free_idx[a]] = ws->wstar[ws->free_idx[a]];
        /* Full step: w minimises J on this working set; check the bound multipliers
         * v_k = G_k . y, or (primal solve: y not formed) -G_k . e / lam. */
        const float scale = dual ? dual_error_scale(ws, m) : residual(ws, m, K) / lam;
        int worst = -1;
        float worst_v = 0.0f;
        if (dual && m == 2) {
            /* one ball, written out: v_k = G_k . y with y in registers */
            const float y0 = ws->y[0], y1 = ws->y[1];
            const float *g0 = ws->G[0], *g1 = ws->G[1];
            for (int k = 0; k < K; ++k) {
                const int s = ws->status[k];
                if (s != MM_LOW && s != MM_UP)
                    continue;
                const float v = g0[k] * y0 + g1[k] * y1;
                const float viol = s == MM_LOW ? v : ws->ub[k] - v;
                if (viol > worst_v && viol > ws->gnorm[k] * scale) { /* cheap test first */
                    worst_v = viol;
                    worst = k;
                }
            }
        } else {
            for (int k = 0; k < K; ++k) {
                const int s = ws->status[k];
                if (s != MM_LOW && s != MM_UP)
                    continue;
                float v = 0.0f;
                if (dual) {
                    for (int i = 0; i < m; ++i)
                        v += ws->G[i][k] * ws->y[i];
                } else {
                    for (int i = 0; i < m; ++i)
                        v -= ws->G[i][k] * ws->e[i];
                    v /= lam;
                }
                const float viol = s == MM_LOW ? v : ws->ub[k] - v;
                if (viol > worst_v && viol > ws->gnorm[k] * scale) { /* cheap test first */
                    worst_v = viol;
                    worst = k;
                }
            }
        }
        if (worst < 0) {
            *converged = 1;
            return it;
        }
        free_coil(ws, m, worst);
    }
    *converged = 0;
    return it;
}

static void cold_start(mm_alloc_ws_t *ws, int K)
{
    for (int k = 0; k < K; ++k) {
        ws->w[k] = 0.0f;
        ws->status[k] = ws->ub[k] <= 0.0f ? MM_EXCL : MM_LOW;
    }
}

/* Cheap cold guess: the unconstrained ridge solution clipped into the box (_projected_start). */
static void projected_start(mm_alloc_ws_t *ws, int m, int K, float lam)
{
    for (int k = 0; k < K; ++k) {
        ws->w[k] = 0.0f;
        ws->status[k] = ws->ub[k] <= 0.0f ? MM_EXCL : MM_FREE;
    }
    working_set(ws, m, K);
    solve_free(ws, m, lam);
    for (int k = 0; k < K; ++k) {
        if (ws->status[k] == MM_EXCL)
            continue;
        const float v = ws->wstar[k];
        if (!(v > 0.0f)) {
            ws->status[k] = MM_LOW;
        } else if (v >= ws->ub[k]) {
            ws->status[k] = MM_UP;
            ws->w[k] = ws->ub[k];
        } else {
            ws->w[k] = v;
        }
    }
}

/* Keep the previous working set where it is still consistent with the new box (_warm_start). */
static void warm_start(mm_alloc_ws_t *ws, int K)
{
    for (int k = 0; k < K; ++k) {
        const int s = ws->status[k];
        if (ws->ub[k] <= 0.0f) {
            ws->status[k] = MM_EXCL;
            ws->w[k] = 0.0f;
        } else if (s == MM_EXCL || s == MM_LOW || !(ws->w[k] >= 0.0f)) {
            ws->status[k] = MM_LOW;
            ws->w[k] = 0.0f;
        } else if (s == MM_UP || ws->w[k] >= ws->ub[k]) {
            ws->status[k] = MM_UP;
            ws->w[k] = ws->ub[k];
        } else {
            ws->status[k] = MM_FREE;
        }
    }
}

/* Warm attempt (if warm), else the projected cold start; then the plain cold
 * start on hitting the cap (_solve_exact).  G, F, ub in ws; returns iterations. */
int mm_solve_exact(mm_alloc_ws_t *ws, int m, int K, float lam, int max_iter, int warm,
                   int *converged)
{
    /* gnorm[k] = c eps |G_k|: the sign tests' tolerance per unit error scale; both
     * error bounds carry c = K + m + 2 roundings (K + 1 terms accumulated into r
     * or e, m in the dot products). */
    const float c_tol = (float)(K + m + 2) * FLT_EPSILON;
    for (int k = 0; k < K; ++k) {
        float s = 0.0f;
        for (int i = 0; i < m; ++i)
            s += ws->G[i][k] * ws->G[i][k];
        ws->gnorm[k] = c_tol * sqrtf(s);
    }
    if (warm)
        warm_start(ws, K);
    else
        projected_start(ws, m, K, lam);
    int total = active_set(ws, m, K, lam, max_iter, converged);
    if (*converged)
        return total;
    cold_start(ws, K);
    return total + active_set(ws, m, K, lam, max_iter, converged);
}

/* Whole allocation for B balls (_allocate_kernel + Allocator.solve).  Non-finite
 * input or intermediate results switch every coil off and forget the warm start. */
int mm_allocate(mm_alloc_ws_t *ws, const mm_alloc_params_t *prm, const float coil_xy[][2],
                int K, float strength, float depth, float q, float c3, const float pos[][3],
                const float forces[][2], int B, int warm_start_flag, mm_alloc_result_t *res)
{
    const int m = 2 * B;
    const float lam = prm->regularization;
    int finite = 1;
    for (int b = 0; b < B; ++b) {
        for (int j = 0; j < 3; ++j)
            if (!mm_isfinite(pos[b][j]))
                finite = 0;
        for (int j = 0; j < 2; ++j)
            if (!mm_isfinite(forces[b][j]))
                finite = 0;
    }
    int flag = MM_FLAG_OK;
    int iters = 0;
    float cost = 0.0f;
    if (finite) {
        const float r2x = prm->exclusion_radius_m * prm->exclusion_radius_m;
        for (int k = 0; k < K; ++k)
            ws->ub[k] = 1.0f;
        for (int b = 0; b < B; ++b) {
            const float x = pos[b][0], yb = pos[b][1], h = pos[b][2];
            mm_gain_kernel(x, yb, h, coil_xy, K, strength, depth, ws->G[2 * b],
                           ws->G[2 * b + 1]);
            ws->F[2 * b] = forces[b][0];
            ws->F[2 * b + 1] = forces[b][1];
            for (int k = 0; k < K; ++k) {
                const float dx = coil_xy[k][0] - x, dy = coil_xy[k][1] - yb;
                if (dx * dx + dy * dy < r2x)
                    ws->ub[k] = 0.0f;
            }
        }
        int ok = 0;
        iters = mm_solve_exact(ws, m, K, lam, prm->max_iterations,
                               warm_start_flag && ws->has_solution, &ok);
        if (!ok)
            flag = MM_FLAG_NOT_CONVERGED;
        /* one pass: clamp (a no-op for feasible iterates; NaN stays), e = G w - F
         * over the coils that carry weight, lam |w|^2; NaN anywhere reaches cost */
        float reg = 0.0f;
        for (int i = 0; i < m; ++i)
            ws->e[i] = -ws->F[i];
        for (int k = 0; k < K; ++k) {
            const float wk = mm_clamp(ws->w[k], 0.0f, ws->ub[k]);
            ws->w[k] = wk;
            if (wk != 0.0f) { /* false for NaN: the test below catches it */
                reg += wk * wk;
                for (int i = 0; i < m; ++i)
                    ws->e[i] += ws->G[i][k] * wk;
            } else if (!(wk == 0.0f)) {
                reg = NAN;
            }
        }
        cost = lam * reg;
        for (int i = 0; i < m; ++i)
            cost += ws->e[i] * ws->e[i];
        const int good = mm_isfinite(cost);
        if (!good)
            flag = MM_FLAG_NONFINITE;
    } else {
        flag = MM_FLAG_BAD_INPUT;
    }
    res->flag = flag;
    res->iterations = iters;
    if (flag >= MM_FLAG_BAD_INPUT) {
        /* Lost ball or overflow: all coils off and forget the warm start. */
        for (int k = 0; k < K; ++k) {
            ws->w[k] = 0.0f;
            ws->status[k] = MM_LOW;
            res->activations[k] = 0.0f;
            res->weights[k] = 0.0f;
        }
        for (int b = 0; b < B; ++b) {
            res->force_n[b][0] = res->force_n[b][1] = 0.0f;
            res->residual_n[b] = INFINITY;
        }
        res->cost = INFINITY;
        ws->has_solution = 0;
        return flag;
    }
    ws->has_solution = 1;
    mm_weights_to_activations(ws->w, K, q, c3, res->activations);
    for (int k = 0; k < K; ++k)
        res->weights[k] = ws->w[k];
    for (int b = 0; b < B; ++b) {
        const float ex = ws->e[2 * b], ey = ws->e[2 * b + 1];
        res->force_n[b][0] = ws->F[2 * b] + ex;
        res->force_n[b][1] = ws->F[2 * b + 1] + ey;
        res->residual_n[b] = sqrtf(ex * ex + ey * ey);
    }
    res->cost = cost;
    return flag;
}
