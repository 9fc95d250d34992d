/* Runs the generated vectors against the firmware core; the same file runs on
 * the host (run_host.c) and under QEMU (target/main_vectors.c).  Prints one
 * line per group, "PASS passed/total" at the end, and with a clock the largest
 * count of one mm_step call (instructions under QEMU -icount). */
#include <math.h>
#include <string.h>

#include "vectors.h"

static char line[160];

/* minimal formatting (no printf on the target) */
static char *put_u(char *p, uint32_t v)
{
    char tmp[12];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n > 0)
        *p++ = tmp[--n];
    return p;
}

static char *put_s(char *p, const char *s)
{
    while (*s)
        *p++ = *s++;
    return p;
}

static void report(vec_put_fn put, const char *group, uint32_t passed, uint32_t total,
                   uint32_t first_fail)
{
    char *p = put_s(line, group);
    p = put_s(p, " ");
    p = put_u(p, passed);
    p = put_s(p, "/");
    p = put_u(p, total);
    if (passed != total) {
        p = put_s(p, " first_fail=");
        p = put_u(p, first_fail);
    }
    *p = '\0';
    put(line);
}

static int within(float got, float exp, float tol)
{
    if (isnan(exp))
        return isnan(got);
    return fabsf(got - exp) <= tol; /* false for a NaN got */
}

/* Markers around one traced step (a build with VEC_TRACE_CASE/VEC_TRACE_TICK):
 * the host finds their addresses in the ELF and counts the instructions between. */
__attribute__((noinline)) void vec_marker_begin(void);
__attribute__((noinline)) void vec_marker_end(void);
__attribute__((noinline)) void vec_marker_begin(void) { __asm volatile("" ::: "memory"); }
__attribute__((noinline)) void vec_marker_end(void) { __asm volatile("" ::: "memory"); }

static mm_step_t step;
static mm_command_t cmd;

int run_vectors(vec_put_fn put, vec_clock_fn clock, uint32_t overhead)
{
    uint32_t all_pass = 0u, all_total = 0u;
    const int K = vk_n_coils;
    uint32_t pass = 0u, first = 0u;
#ifndef VEC_TRACE_CASE
    /* gain kernel (Eq. 1.5) */
    for (int i = 0; i < vk_n_gain; ++i) {
        float gx[16], gy[16];
        mm_gain_kernel(vk_gain_pos[i][0], vk_gain_pos[i][1], vk_gain_pos[i][2], vk_coil_xy, K,
                       vk_strength, vk_depth, gx, gy);
        int ok = 1;
        for (int k = 0; k < K; ++k)
            ok &= within(gx[k], vk_gain_exp[i][0][k], vk_gain_tol[i][0][k]) &&
                  within(gy[k], vk_gain_exp[i][1][k], vk_gain_tol[i][1][k]);
        if (ok)
            ++pass;
        else if (pass == (uint32_t)i)
            first = (uint32_t)i;
    }
    report(put, "gain", pass, (uint32_t)vk_n_gain, first);
    all_pass += pass;
    all_total += (uint32_t)vk_n_gain;
    /* f^-1 (Eq. 1.3) */
    pass = 0u;
    for (int i = 0; i < vk_n_w; ++i) {
        float u;
        mm_weights_to_activations(&vk_w_in[i], 1, vk_q, vk_c3, &u);
        if (within(u, vk_u_exp[i], vk_u_tol[i]))
            ++pass;
        else if (pass == (uint32_t)i)
            first = (uint32_t)i;
    }
    report(put, "inverse", pass, (uint32_t)vk_n_w, first);
    all_pass += pass;
    all_total += (uint32_t)vk_n_w;
    /* allocation (warm-started sequence, then cold problems) */
    pass = 0u;
    static mm_alloc_ws_t ws[MM_MAX_BALLS + 1];
    const mm_alloc_params_t prm = {vk_alloc_lam, vk_alloc_rexcl, vk_alloc_maxit};
    memset(ws, 0, sizeof ws);
    for (int i = 0; i < vk_n_alloc; ++i) {
        const vec_alloc_t *a = &vk_alloc[i];
        static mm_alloc_result_t res;
        mm_allocate(&ws[a->n_balls], &prm, vk_coil_xy, K, vk_strength, vk_depth, vk_q, vk_c3,
                    a->pos, a->force, a->n_balls, a->warm, &res);
        int ok = 1;
        for (int k = 0; k < K; ++k)
            ok &= within(res.activations[k], a->u_exp[k], a->u_tol[k]);
        if (ok)
            ++pass;
        else if (pass == (uint32_t)i)
            first = (uint32_t)i;
    }
    report(put, "allocation", pass, (uint32_t)vk_n_alloc, first);
    all_pass += pass;
    all_total += (uint32_t)vk_n_alloc;
#endif
    /* whole steps */
    uint32_t max_count = 0u;
    for (int c = 0; c < v_n_cases; ++c) {
        const vec_case_t *vc = &v_cases[c];
#ifdef VEC_TRACE_CASE
        if (c != VEC_TRACE_CASE)
            continue;
#endif
        if (mm_configure(&step, vc->config, vc->config_size) != 0) {
            report(put, vc->name, 0u, (uint32_t)vc->n_ticks, 0u);
            all_total += (uint32_t)vc->n_ticks;
            continue;
        }
        mm_step_reset(&step, 0.0, vc->init);
        const int B = step.cfg.n_balls;
        pass = 0u;
        first = 0u;
        uint32_t case_max = 0u, case_argmax = 0u;
        for (int i = 0; i < vc->n_ticks; ++i) {
            const vec_tick_t *t = &vc->ticks[i];
            const uint32_t t0 = clock ? clock() : 0u;
#ifdef VEC_TRACE_TICK
            if (i == VEC_TRACE_TICK)
                vec_marker_begin();
#endif
            mm_step(&step, t->t_s, vc->meas + t->meas_first, t->n_meas, t->driver_ok,
                    t->driver_age_s, &cmd);
#ifdef VEC_TRACE_TICK
            if (i == VEC_TRACE_TICK) {
                vec_marker_end();
                return 0;
            }
#endif
            if (clock) {
                const uint32_t n = clock() - t0 - overhead;
                if (n > case_max) {
                    case_max = n;
                    case_argmax = (uint32_t)i;
                }
            }
            int ok = cmd.all_off == t->all_off;
            const float *exp = vc->expected + (long)i * K, *tol = vc->tol + (long)i * K;
            for (int k = 0; k < K; ++k) {
                const float u = cmd.activations[k];
                ok &= u >= 0.0f && u <= 1.0f && within(u, exp[k], tol[k]);
            }
            if (!t->ill_posed && !cmd.all_off) {
                const float *e = vc->estimate + (long)i * MM_MAX_BALLS * 4;
                for (int b = 0; b < B; ++b)
                    for (int j = 0; j < 4; ++j)
                        ok &= within(cmd.estimate[b][j], e[4 * b + j],
                                     j < 2 ? vc->est_tol_x : vc->est_tol_v);
            }
            if (ok)
                ++pass;
            else if (pass == (uint32_t)i)
                first = (uint32_t)i;
        }
        report(put, vc->name, pass, (uint32_t)vc->n_ticks, first);
        if (clock) {
            char *q = put_s(line, "max_step_count ");
            q = put_s(q, vc->name);
            q = put_s(q, " ");
            q = put_u(q, case_max);
            q = put_s(q, " at_tick ");
            q = put_u(q, case_argmax);
            *q = '\0';
            put(line);
        }
        all_pass += pass;
        all_total += (uint32_t)vc->n_ticks;
        if (case_max > max_count)
            max_count = case_max;
    }
    char *p = put_s(line, "PASS ");
    p = put_u(p, all_pass);
    p = put_s(p, "/");
    p = put_u(p, all_total);
    if (clock) {
        p = put_s(p, " max_step_count=");
        p = put_u(p, max_count);
    }
    *p = '\0';
    put(line);
    return (int)(all_total - all_pass);
}
