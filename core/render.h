/* The pearl renderer core: a sphere of nacre under distant lights, seen by an orthographic
 * camera, rendered as the model's component images (diffuse, interference, highlight, mirror,
 * blur, texture) and their composite with alpha. Pure computation: no file I/O; everything a
 * render needs is precomputed once by render_prepare, so pixels only read lookup tables.
 *
 * Frames: the camera frame has x to the image right, y up, z toward the camera (the camera
 * looks along −z); the view direction is v = (0, 0, 1) everywhere. Pixel values are radiance
 * in the units of the lights' power (irradiance on a surface facing the light), linear sRGB:
 * a white Lambertian surface facing a light of power P gives P/π. */
#ifndef PEARLRIG_RENDER_H
#define PEARLRIG_RENDER_H

#include <stdint.h>

#include "illuminant.h"
#include "image.h"
#include "nacre.h"

#define RENDER_MAX_LIGHTS 16

enum render_component {
	RENDER_DIFFUSE,
	RENDER_INTERFERENCE,
	RENDER_HIGHLIGHT,
	RENDER_MIRROR,
	RENDER_BLUR,
	RENDER_TEXTURE,
	RENDER_COMPONENT_COUNT
};

/* Component mask bits; RENDER_MASK_COMPOSITE asks for the composite of the enabled ones. */
#define RENDER_MASK(c) (1u << (c))
#define RENDER_MASK_COMPOSITE (1u << RENDER_COMPONENT_COUNT)
#define RENDER_MASK_ALL ((1u << (RENDER_COMPONENT_COUNT + 1)) - 1u)

/* "diffuse", "interference", ... */
const char *render_component_name(enum render_component c);

/* How the blur (subsurface glow) is modelled. */
enum render_blur_model {
	/* The paper's fast approximation: Beckmann lobes widening and tinting with depth. */
	RENDER_BLUR_LAYERED,
	/* The Monte Carlo subsurface BRDF table (issue 4). Not implemented yet: render_prepare
	 * returns -EOPNOTSUPP for it. */
	RENDER_BLUR_MONTE_CARLO_TABLE,
};

/* Layered blur: sum over i = 1..layers of w_i × tint_i × Beckmann lobe of width
 * m_i = m (1 + growth i), w_i ∝ decay^i with Σ w_i = strength, tint_i = albedo^(i/layers). */
struct render_blur {
	enum render_blur_model model;
	int layers;      /* N, 1..32 */
	double growth;   /* width growth per layer, >= 0 */
	double decay;    /* geometric weight ratio between layers, > 0 */
	double strength; /* Σ w_i, >= 0 */
};

struct render_pearl {
	double diameter_mm;
	const struct nacre_tables *tables; /* built by the caller; must outlive the context */
	double body_rgb[3];                /* linear RGB albedo in [0, 1] */
	double roughness_m;                /* Beckmann m of the outer surface, > 0 */
	double diffuse_strength;           /* multiplies the body-colour Lambert term */
	double interference_strength;      /* multiplies the luminous-body term (radiance P s R/π) */
	double highlight_strength;         /* multiplies the microfacet highlight, 1 = physical */
	double mirror_strength;            /* multiplies the Fresnel mirror, 1 = physical */
	double grain_strength;             /* bump tilt scale in radians (≈ largest tilt), >= 0 */
	double grain_size_mm;              /* grain feature size on the surface, > 0 */
	double grain_sheen;                /* sheen albedo added by the grain at full noise, >= 0 */
	double blemish_density_per_mm2;    /* spots per mm² of surface, >= 0 */
	double blemish_radius_mm;          /* spot radius on the surface, > 0 */
	double blemish_albedo;             /* dull grey albedo of a spot, in [0, 1] */
	uint64_t seed;                     /* texture (grain and spots) */
	/* Rotation from the pearl's own frame to the camera frame (row-major, orthonormal):
	 * x_camera = orientation · x_pearl. Texture is attached to the pearl frame. */
	double orientation[3][3];
};

/* Orthographic camera looking along −z; the pearl is centred and its diameter spans
 * fill × min(width, height) pixels. */
struct render_camera {
	int width, height;
	double fill; /* (0, 1]; default 0.8 */
};

/* A distant light: l = (sin EL cos AZ, sin EL sin AZ, cos EL) in the camera frame. */
struct render_light {
	double az_deg; /* around the camera axis: 0 image right, 90 image up */
	double el_deg; /* from the camera axis: 0 light from the camera */
	double power;  /* irradiance on a surface facing the light, >= 0 */
	struct illuminant spectrum;
};

enum render_surroundings_kind { RENDER_SURROUNDINGS_UNIFORM, RENDER_SURROUNDINGS_GRADIENT };

/* The enclosure seen in the mirror: uniform top_rgb, or a vertical gradient in the reflected
 * direction's y: L = bottom + (top − bottom)(r_y + 1)/2. Radiance, linear RGB, >= 0. */
struct render_surroundings {
	enum render_surroundings_kind kind;
	double bottom_rgb[3];
	double top_rgb[3];
};

struct render_scene {
	struct render_pearl pearl;
	struct render_camera camera;
	int light_count; /* 0..RENDER_MAX_LIGHTS */
	struct render_light lights[RENDER_MAX_LIGHTS];
	struct render_surroundings surroundings;
	struct render_blur blur;
	unsigned mask; /* RENDER_MASK bits to compute */
};

/* The paper's three appearance controls, each in [0, 1]. */
struct render_controls {
	double depth;  /* 深み感 */
	double luster; /* 輝き感 */
	double grain;  /* きめ感 */
};

/* Defaults: 8 mm white sphere (body 0.9, 0.88, 0.84), tables NULL (the caller sets them), one
 * D65 light of power 1 at AZ 45°, EL 30°, 256 × 256 at fill 0.8, a dim grey uniform
 * enclosure, identity orientation, every component, and controls (0.5, 0.5, 0.5) applied. */
void render_scene_default(struct render_scene *scene);
void render_blur_default(struct render_blur *blur);

/* Map the controls to physical parameters (clamped to [0, 1]):
 *   depth  d: interference_strength = 0.1 + 0.9 d, diffuse_strength = 0.5 − 0.3 d
 *             (a deep pearl shows its luminous body more and its flat body colour less);
 *   luster l: roughness m = 0.35 (0.05/0.35)^l (0.35 at 0, 0.05 at 1, geometric),
 *             blur growth = 1.2 − 0.9 l (a dull pearl's glow spreads wider),
 *             blur strength = 0.3 − 0.15 l;
 *   grain  g: grain_strength = 0.12 g rad, grain_sheen = 0.04 g. */
void render_controls_apply(const struct render_controls *controls, struct render_scene *scene);

/* Rotation matrix for a turn of angle_deg about axis (need not be unit). */
void render_rotation_axis_angle(const double axis[3], double angle_deg, double r[3][3]);

struct render_context; /* opaque: every per-render table, allocated once */

/* Validate the scene and precompute the lookup tables. Returns 0, -EINVAL (a bad parameter,
 * tables missing), -EOPNOTSUPP (a blur model not implemented), -ENOMEM. */
int render_prepare(const struct render_scene *scene, struct render_context **ctx);
void render_context_free(struct render_context *ctx);

/* One image per component (3 channels) and the composite (4 channels: RGB and alpha =
 * pixel coverage; colour and alpha 0 outside the pearl). Images not asked for stay empty. */
struct render_output {
	struct image component[RENDER_COMPONENT_COUNT];
	struct image composite;
};

/* Allocate the images the scene's mask asks for at the camera's size. Returns 0, -ENOMEM. */
int render_output_init(struct render_output *out, const struct render_scene *scene);
void render_output_free(struct render_output *out);

/* Render every masked component. Deterministic whatever the thread count. Returns 0, or
 * -EINVAL when out does not match the context (size, missing image). */
int render_components(const struct render_context *ctx, struct render_output *out);

/* Shade one surface point for an arbitrary view direction, exactly as a pixel is shaded:
 * point is the geometric normal (a unit vector in the camera frame), view a unit vector
 * toward the viewer. out[c] is each component's radiance (0 for masked-off ones). */
void render_shade(const struct render_context *ctx, const double point[3], const double view[3],
		  double out[RENDER_COMPONENT_COUNT][3]);

/* The physics pieces the lookup tables are built from (double precision references).
 * Beckmann D(δ) = exp(−tan²δ/m²)/(π m² cos⁴δ), normalised so ∫ D cos δ dω = 1. */
double render_beckmann_d(double cos_delta, double m);
/* Smith masking for Beckmann, Walter et al. 2007 rational approximation (their eq. 27). */
double render_beckmann_g1(double cos_theta, double m);

#endif
