/* magman plant: the simplified ball model (magman/dynamics/simplified.py) in C99, double.
 *
 * The twin's plant beside the float32 controller core: B balls on a centre
 * surface of revolution, driven by K coil weights held over a period, advanced
 * by the same classical RK4 substeps, with the same IEEE operations in the same
 * order, as simplified_advance_into (so that it equals the compiled Python plant
 * to rounding; tests/test_plant_c.py).  Self-contained: this header and
 * src/plant.c need only <math.h>, not the controller core, so that a plant-only
 * build (an FMU) ships these two files.
 *
 * State per ball: x, y [m], vx, vy [m/s] (row-major, B x 4).  No heap, no
 * globals: the caller owns the parameters, the state and the scratch.
 */
#ifndef MAGMAN_PLANT_H
#define MAGMAN_PLANT_H

#define MM_PLANT_MAX_COILS 64   /* 8 x 8, as MM_MAX_COILS */
#define MM_PLANT_MAX_SURFACE 3  /* parameters of the largest surface kind */
#define MM_PLANT_WORK_SLOTS 10  /* scratch: MM_PLANT_WORK_SLOTS * 4 * B doubles */

/* Surface kinds (magman/surface.py). */
#define MM_PLANT_PLANE 0                /* h = 0 */
#define MM_PLANT_FLAT_ARC 1             /* p = R, r */
#define MM_PLANT_FLAT_PARABOLA 2        /* p = R, a */
#define MM_PLANT_FLAT_PARABOLA_OFFSET 3 /* p = R, a, rb */
#define MM_PLANT_CONE 4                 /* p = tan(alpha) */
#define MM_PLANT_SPHERE 5               /* p = Rs */

/* Event codes of mm_plant_advance (magman.dynamics.EVENTS), and bad input. */
#define MM_PLANT_OK 0
#define MM_PLANT_LEFT_SURFACE 1 /* a ball passed rho_max: the state is the last substep's start */
#define MM_PLANT_NON_FINITE 2   /* a non-finite state: the same */
#define MM_PLANT_BAD_INPUT (-1) /* parameters out of range: the state is untouched */

/* The plant's constants, the columns of magman.layouts.FP the plant reads
 * (member_steps.advance_one), the surface row sp and the plant's coils. */
typedef struct {
    int kind;                                /* surface kind (MM_PLANT_*) */
    int n_coils;                             /* K, <= MM_PLANT_MAX_COILS */
    double surface[MM_PLANT_MAX_SURFACE];    /* the kind's parameters [m or 1/m] */
    double coil_xy[MM_PLANT_MAX_COILS][2];   /* coil axes [m] */
    double strength;                         /* coil field strength [N m^5] */
    double depth;                            /* coil points below the flat region [m] */
    double mass;                             /* ball mass [kg] */
    double inertance;                        /* 7/5 m [kg] */
    double gravity[3];                       /* platform-frame gravity [m/s^2] */
    double friction_b;                       /* viscous friction [kg/s] */
    double rolling_resistance;               /* mu_r [-] */
    double attraction;                       /* ball-ball c in c / d^4 [N m^4] */
    double ball_radius;                      /* [m] */
    double restitution;                      /* ball-ball impacts [-] */
    double physics_dt;                       /* longest substep [s] */
    double rho_max;                          /* a ball beyond it has left [m] */
} mm_plant_params_t;

/* Height, gradient and Hessian of the centre surface at (x, y) (surface_local):
 * out = h [m], hx, hy [-], hxx, hxy, hyy [1/m]. */
void mm_plant_surface_local(const mm_plant_params_t *p, double x, double y, double out[6]);

/* Advance B balls' state (B x 4) over dt [s] with the coil weights w (K) held,
 * in place; returns an event code.  work: MM_PLANT_WORK_SLOTS * 4 * B doubles.
 * impacts (may be NULL) is incremented by the ball-ball impacts faster than 1 mm/s. */
int mm_plant_advance(const mm_plant_params_t *p, double *state, const double *w, int n_balls,
                     double dt, double *work, long *impacts);

/* sizeof(mm_plant_params_t) and offsetof of its members in declaration order
 * (kind, n_coils, surface, coil_xy, strength, ..., rho_max) into offsets
 * (MM_PLANT_N_FIELDS), for the ctypes binding's layout check. */
#define MM_PLANT_N_FIELDS 16
unsigned mm_plant_sizeof_params(void);
void mm_plant_offsets(unsigned offsets[MM_PLANT_N_FIELDS]);

#endif
