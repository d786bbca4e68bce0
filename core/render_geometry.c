/* Pearl shapes: see render_geometry.h. */
#include "render_geometry.h"

#include <errno.h>
#include <math.h>

#define MARCH_STEPS 16
#define REFINE_STEPS 20
#define RELIEF_FREQ 1.5f

int render_geometry_check(const struct render_pearl *p)
{
	switch (p->shape) {
	case RENDER_SHAPE_SPHERE:
	case RENDER_SHAPE_BAROQUE:
		break;
	case RENDER_SHAPE_OVAL:
		if (!(p->axis_ratio > 1 && p->axis_ratio <= 3))
			return -EINVAL;
		break;
	case RENDER_SHAPE_BUTTON:
		if (!(p->axis_ratio >= 0.3 && p->axis_ratio < 1))
			return -EINVAL;
		break;
	case RENDER_SHAPE_DROP:
		if (!(p->axis_ratio >= 0.3 && p->axis_ratio <= 3) ||
		    !(p->taper >= -0.3 && p->taper <= 0.3))
			return -EINVAL;
		break;
	default:
		return -EINVAL;
	}
	if (p->shape == RENDER_SHAPE_BAROQUE &&
	    !(p->relief_amplitude >= 0 && p->relief_amplitude <= 0.25))
		return -EINVAL;
	for (int k = 0; k < 3; k++)
		if (!isfinite(p->position_mm[k]))
			return -EINVAL;
	return 0;
}

void render_geometry_init(struct render_geometry *g, const struct render_pearl *p)
{
	double a = p->diameter_mm / 2, ratio = 1;

	g->shape = p->shape;
	/* a baroque pearl without relief is the sphere, and is rendered as one */
	if (p->shape == RENDER_SHAPE_BAROQUE && p->relief_amplitude == 0)
		g->shape = RENDER_SHAPE_SPHERE;
	if (p->shape == RENDER_SHAPE_OVAL || p->shape == RENDER_SHAPE_BUTTON ||
	    p->shape == RENDER_SHAPE_DROP)
		ratio = p->axis_ratio;
	g->a_mm = (float)a;
	g->c_mm = (float)(a * ratio);
	g->inv_a2 = (float)(1 / (a * a));
	g->inv_c2 = (float)(1 / (a * ratio * a * ratio));
	g->taper = p->shape == RENDER_SHAPE_DROP ? (float)p->taper : 0;
	g->relief = p->shape == RENDER_SHAPE_BAROQUE ? (float)(a * p->relief_amplitude) : 0;
	g->r_min_mm = (float)(fmin(a, a * ratio) * (1 - fabs(g->taper)) - g->relief);
	g->r_max_mm = (float)(fmax(a, a * ratio) * (1 + fabs(g->taper)) + g->relief);
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			g->rot[i][j] = (float)p->orientation[i][j];
	render_noise_init(&g->noise, p->relief_seed, 3);
}

static inline void to_pearl(const struct render_geometry *g, const float w[3], float p[3])
{
	for (int k = 0; k < 3; k++)
		p[k] = g->rot[0][k] * w[0] + g->rot[1][k] * w[1] + g->rot[2][k] * w[2];
}

static inline void to_world(const struct render_geometry *g, const float p[3], float w[3])
{
	for (int k = 0; k < 3; k++)
		w[k] = g->rot[k][0] * p[0] + g->rot[k][1] * p[1] + g->rot[k][2] * p[2];
}

/* The spheroid's r_s = (u_⊥²/a² + u_z²/c²)^(−1/2) at the unit direction u (pearl frame). */
static inline __attribute__((always_inline)) float spheroid_r(const struct render_geometry *g,
							      float u0, float u1, float u2)
{
	float s2 = (u0 * u0 + u1 * u1) * g->inv_a2 + u2 * u2 * g->inv_c2;

	return 1 / sqrtf(s2);
}

float render_geometry_radius(const struct render_geometry *g, const float u[3], float grad[3])
{
	if (g->shape == RENDER_SHAPE_BAROQUE) {
		/* r = R (1 + A n(F u)): ∂r/∂u = R A F ∇n */
		float q[3] = { RELIEF_FREQ * u[0], RELIEF_FREQ * u[1], RELIEF_FREQ * u[2] }, gn[3];
		float n = render_noise_eval(&g->noise, q, gn);

		for (int k = 0; k < 3; k++)
			grad[k] = g->relief * RELIEF_FREQ * gn[k];
		return g->a_mm + g->relief * n;
	} else {
		/* ∂r_s/∂u = −r_s³ (u_x/a², u_y/a², u_z/c²); taper r = r_s (1 + τ u_z),
		 * ∂r/∂u = (1 + τ u_z) ∂r_s/∂u + τ r_s e_z */
		float rs = spheroid_r(g, u[0], u[1], u[2]), rs3 = rs * rs * rs, t = 1 + g->taper * u[2];

		grad[0] = -t * rs3 * u[0] * g->inv_a2;
		grad[1] = -t * rs3 * u[1] * g->inv_a2;
		grad[2] = -t * rs3 * u[2] * g->inv_c2 + g->taper * rs;
		return rs * t;
	}
}

/* |x| − r(x/|x|) at x = q + s d for the spheroids and the drop, and |x| in *len (the value
 * is meaningless where |x| ≤ 1e-20: radial_f's then). */
static inline __attribute__((always_inline)) float
tapered_f(const struct render_geometry *g, const float q[3], const float d[3], float s, float *len)
{
	float x0 = q[0] + s * d[0], x1 = q[1] + s * d[1], x2 = q[2] + s * d[2];
	float l = sqrtf(x0 * x0 + x1 * x1 + x2 * x2), u0 = x0 / l, u1 = x1 / l, u2 = x2 / l;

	*len = l;
	return l - spheroid_r(g, u0, u1, u2) * (1 + g->taper * u2);
}

/* f(s) = |x| − r(x/|x|) at x = q + s d (pearl frame). */
static inline float radial_f(const struct render_geometry *g, const float q[3], const float d[3],
			     float s)
{
	float x[3], gr[3], len, u[3], f;

	if (g->shape != RENDER_SHAPE_BAROQUE) {
		f = tapered_f(g, q, d, s, &len);
		return len > 1e-20f ? f : -g->r_min_mm;
	}
	for (int k = 0; k < 3; k++)
		x[k] = q[k] + s * d[k];
	len = sqrtf(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
	if (!(len > 1e-20f))
		return -g->r_min_mm;
	for (int k = 0; k < 3; k++)
		u[k] = x[k] / len;
	return len - render_geometry_radius(g, u, gr);
}

/* tapered_f at the march's points s = −half + step i, i = 1 .. MARCH_STEPS, into f[i − 1]
 * and |x| there into len[i − 1], several points at a time (radial_f's values where
 * |x| > 1e-20; the caller takes its −r_min elsewhere). */
static void drop_march(const struct render_geometry *g, const float q[3], const float d[3],
		       float half, float step, float f[MARCH_STEPS], float len[MARCH_STEPS])
{
#pragma omp simd
	for (int i = 0; i < MARCH_STEPS; i++)
		f[i] = tapered_f(g, q, d, -half + step * (float)(i + 1), &len[i]);
}

/* Bracket the first sign change of f along the chord of the bounding sphere: 1 and [*s0, *s1]
 * with f(s0) >= 0 > f(s1), or 0. */
static int bracket(const struct render_geometry *g, const float q[3], const float d[3], float b2,
		   float *s0, float *s1, float *f0, float *f1)
{
	float rmax2 = g->r_max_mm * g->r_max_mm, rmin2 = g->r_min_mm * g->r_min_mm, half, step;
	float sp, fp, march[MARCH_STEPS], march_len[MARCH_STEPS];

	if (b2 >= rmax2)
		return 0;
	half = sqrtf(rmax2 - b2);
	sp = -half;
	fp = radial_f(g, q, d, sp);
	if (fp < 0)
		fp = 0; /* the bounding sphere is outside the surface: rounding only */
	if (b2 < rmin2) {
		/* the ray enters the inner sphere, inside the surface */
		*s0 = sp;
		*f0 = fp;
		*s1 = -sqrtf(rmin2 - b2);
		*f1 = radial_f(g, q, d, *s1);
		if (*f1 >= 0)
			*f1 = -1e-6f * g->r_min_mm;
		return 1;
	}
	step = 2 * half / MARCH_STEPS;
	if (g->shape == RENDER_SHAPE_DROP)
		drop_march(g, q, d, half, step, march, march_len);
	for (int i = 1; i <= MARCH_STEPS; i++) {
		float s = -half + step * (float)i, f;

		if (g->shape != RENDER_SHAPE_DROP)
			f = radial_f(g, q, d, s);
		else
			f = march_len[i - 1] > 1e-20f ? march[i - 1] : -g->r_min_mm;
		if (f < 0) {
			*s0 = sp;
			*f0 = fp;
			*s1 = s;
			*f1 = f;
			return 1;
		}
		sp = s;
		fp = f;
	}
	return 0;
}

static int hit_spheroid(const struct render_geometry *g, const float qp[3], const float dp[3],
			float *s_out)
{
	/* scaled to the unit sphere: X = (x/a, y/a, z/c); |Q + s D|² = 1 */
	float ia = 1 / g->a_mm, ic = 1 / g->c_mm;
	float Q[3] = { qp[0] * ia, qp[1] * ia, qp[2] * ic }, D[3] = { dp[0] * ia, dp[1] * ia,
								     dp[2] * ic };
	float A = D[0] * D[0] + D[1] * D[1] + D[2] * D[2];
	float B = Q[0] * D[0] + Q[1] * D[1] + Q[2] * D[2];
	float C = Q[0] * Q[0] + Q[1] * Q[1] + Q[2] * Q[2] - 1, disc = B * B - A * C;

	if (disc < 0)
		return 0;
	*s_out = (-B - sqrtf(disc)) / A;
	return 1;
}

static int is_spheroid(const struct render_geometry *g)
{
	return g->shape == RENDER_SHAPE_SPHERE || g->shape == RENDER_SHAPE_OVAL ||
	       g->shape == RENDER_SHAPE_BUTTON;
}

int render_geometry_covers(const struct render_geometry *g, const float q[3], const float d[3])
{
	float qp[3], dp[3], s0, s1, f0, f1;

	to_pearl(g, q, qp);
	to_pearl(g, d, dp);
	if (is_spheroid(g))
		return hit_spheroid(g, qp, dp, &s0);
	return bracket(g, qp, dp, qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2], &s0, &s1, &f0,
		       &f1);
}

/* w in the pearl frame scaled to the unit sphere, (x/a, y/a, z/c), in double. */
static void to_unit_sphere(const struct render_geometry *g, const double w[3], double x[3])
{
	for (int k = 0; k < 3; k++)
		x[k] = g->rot[0][k] * w[0] + g->rot[1][k] * w[1] + g->rot[2][k] * w[2];
	x[0] /= g->a_mm;
	x[1] /= g->a_mm;
	x[2] /= g->c_mm;
}

static double dot3d(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

int render_geometry_outline_crossing(const struct render_geometry *g, const double o0[3],
				     const double o1[3], const double d0[3], const double d1[3],
				     double *t)
{
	double O[3], F[3], D[3], E[3], q2, q1, q0, root[2];
	int nr = 0;

	if (!is_spheroid(g))
		return 0;
	to_unit_sphere(g, o0, O);
	to_unit_sphere(g, o1, F);
	to_unit_sphere(g, d0, D);
	to_unit_sphere(g, d1, E);
	/* in the unit sphere's frame the discriminant is (O·D)² − |D|² (|O|² − 1) with O and D
	 * linear in t and one of them constant: t² q2 + 2 t q1 + q0 */
	if (dot3d(F, F) == 0) {
		double b0 = dot3d(O, D), b1 = dot3d(O, E), c = dot3d(O, O) - 1;

		q2 = b1 * b1 - c * dot3d(E, E);
		q1 = b0 * b1 - c * dot3d(D, E);
		q0 = b0 * b0 - c * dot3d(D, D);
	} else if (dot3d(E, E) == 0) {
		double b0 = dot3d(O, D), b1 = dot3d(F, D), a = dot3d(D, D);

		q2 = b1 * b1 - a * dot3d(F, F);
		q1 = b0 * b1 - a * dot3d(O, F);
		q0 = b0 * b0 - a * (dot3d(O, O) - 1);
	} else {
		return 0;
	}
	/* the roots without cancellation (Numerical Recipes §5.6): r = −(q1 + sgn(q1) √Δ) */
	{
		double disc = q1 * q1 - q0 * q2, r;

		if (!(disc >= 0))
			return 0;
		r = -(q1 + copysign(sqrt(disc), q1));
		if (q2 != 0)
			root[nr++] = r / q2;
		if (r != 0)
			root[nr++] = q0 / r;
	}
	for (int i = 0; i < nr; i++)
		if (root[i] >= 0 && root[i] <= 1) {
			*t = root[i];
			return 1;
		}
	return 0;
}

int render_geometry_hit(const struct render_geometry *g, const float q[3], const float d[3],
			struct render_hit *hit)
{
	float qp[3], dp[3], x[3], np[3], s, len;

	to_pearl(g, q, qp);
	to_pearl(g, d, dp);
	if (is_spheroid(g)) {
		if (!hit_spheroid(g, qp, dp, &s))
			return 0;
		for (int k = 0; k < 3; k++)
			x[k] = qp[k] + s * dp[k];
		/* ∇(x²/a² + y²/a² + z²/c²) */
		np[0] = x[0] * g->inv_a2;
		np[1] = x[1] * g->inv_a2;
		np[2] = x[2] * g->inv_c2;
	} else {
		float s0, s1, f0, f1, gr[3], u[3], r, gu;
		int side = 0;

		if (!bracket(g, qp, dp, qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2], &s0, &s1,
			     &f0, &f1))
			return 0;
		/* Illinois regula falsi (Dowell & Jarratt 1971): the retained end's f is halved
		 * when the same end is kept twice, so the bracket shrinks superlinearly */
		s = s1;
		for (int i = 0; i < REFINE_STEPS; i++) {
			float f;

			s = s0 + (s1 - s0) * f0 / (f0 - f1);
			if (!(s > s0 && s < s1))
				s = 0.5f * (s0 + s1);
			f = radial_f(g, qp, dp, s);
			if (f >= 0) {
				s0 = s;
				f0 = f;
				if (side == 1)
					f1 *= 0.5f;
				side = 1;
			} else {
				s1 = s;
				f1 = f;
				if (side == -1)
					f0 *= 0.5f;
				side = -1;
			}
			if (fabsf(f) < 1e-5f * g->a_mm || s1 - s0 < 1e-5f * g->a_mm)
				break;
		}
		for (int k = 0; k < 3; k++)
			x[k] = qp[k] + s * dp[k];
		len = sqrtf(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
		for (int k = 0; k < 3; k++)
			u[k] = x[k] / len;
		/* ∇f = u − (∇r − (∇r·u) u)/|x| for f(x) = |x| − r(x/|x|) */
		r = render_geometry_radius(g, u, gr);
		(void)r;
		gu = gr[0] * u[0] + gr[1] * u[1] + gr[2] * u[2];
		for (int k = 0; k < 3; k++)
			np[k] = u[k] - (gr[k] - gu * u[k]) / len;
	}
	len = sqrtf(np[0] * np[0] + np[1] * np[1] + np[2] * np[2]);
	for (int k = 0; k < 3; k++) {
		np[k] /= len;
		hit->tex[k] = x[k] / g->a_mm;
	}
	to_world(g, np, hit->normal);
	to_world(g, x, hit->pos_mm);
	return 1;
}
