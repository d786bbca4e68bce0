/* Pearl shapes for the renderer: ray intersection, normals and bounds of the star-shaped
 * surfaces of enum render_shape. Rays are given by the point q of the ray closest to the
 * pearl's centre (relative to the centre, world frame, mm) and the unit direction d, so the
 * ray is x(s) = q + s d with s = 0 at the closest approach: far cameras lose no precision. */
#ifndef PEARLRIG_RENDER_GEOMETRY_H
#define PEARLRIG_RENDER_GEOMETRY_H

#include "render.h"
#include "render_noise.h"

struct render_geometry {
	enum render_shape shape;
	float a_mm, c_mm;        /* equatorial and polar semi-axes of the (base) spheroid */
	float inv_a2, inv_c2;    /* 1/a², 1/c² */
	float taper;             /* DROP */
	float relief;            /* BAROQUE: R × amplitude */
	float r_min_mm, r_max_mm; /* bounds of the radial function */
	float rot[3][3];         /* pearl → world */
	struct render_noise noise; /* BAROQUE relief */
};

struct render_hit {
	float pos_mm[3]; /* the hit relative to the centre, world frame */
	float normal[3]; /* unit outward normal, world frame */
	float tex[3];    /* pearl-frame position / a (the unit normal for a sphere) */
};

/* Check the pearl's shape parameters: 0 or -EINVAL. */
int render_geometry_check(const struct render_pearl *p);
/* Set up from a checked pearl. A BAROQUE pearl of amplitude 0 becomes the SPHERE. */
void render_geometry_init(struct render_geometry *g, const struct render_pearl *p);

/* The first hit of the ray (q, d): 1 and *hit, or 0 for a miss. Spheroids analytically; DROP
 * and BAROQUE bracket the hit inside the bounding sphere (directly when the ray enters the
 * inner sphere r_min, else by 16 uniform steps over the chord) and refine it by at most 20
 * Illinois (regula falsi) steps on f(s) = |x| − r(x/|x|); normals from the radial function's
 * analytic gradient. */
int render_geometry_hit(const struct render_geometry *g, const float q[3], const float d[3],
			struct render_hit *hit);
/* Whether the ray hits (the same bracketing, no refinement): for silhouette coverage. */
int render_geometry_covers(const struct render_geometry *g, const float q[3], const float d[3]);

/* Where the outline crosses the rays x = o(t) + s D(t), o(t) = o0 + t o1, D(t) = d0 + t d1
 * (world frame, relative to the centre; D need not be unit; o1 or d1 zero: a pinhole's rays
 * share the eye, an orthographic camera's their direction), t in [0, 1], for the spheroids:
 * the root of the line's discriminant with the quadric, (o·A D)² − (D·A D)(o·A o − 1), a
 * quadratic in t. 1 and *t, or 0 (another shape, or no root in [0, 1]). */
int render_geometry_outline_crossing(const struct render_geometry *g, const double o0[3],
				     const double o1[3], const double d0[3], const double d1[3],
				     double *t);

/* The radial function r(u) in mm at the pearl-frame unit direction u, and ∂r/∂u (u treated as
 * a free 3-vector) in grad. */
float render_geometry_radius(const struct render_geometry *g, const float u[3], float grad[3]);

#endif
