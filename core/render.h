/* The pearl renderer core: a pearl of nacre (sphere, oval, button, drop or baroque) under
 * distant lights and small disc LEDs, seen by an orthographic camera that frames it or by a
 * pinhole rig camera, rendered as the model's component images (diffuse, interference,
 * highlight, mirror, blur, texture) and their composite with alpha. Pure computation: no file
 * I/O; everything a render needs is precomputed once by render_prepare, so pixels only read
 * lookup tables.
 *
 * Frames: the camera frame has x to the image right, y up, z toward the camera (the camera
 * looks along −z). With the orthographic camera the world ("rig") frame is the camera frame
 * and the view direction is v = (0, 0, 1) everywhere; with the pinhole camera the world is the
 * rig frame in which the camera is posed, and v = −(ray direction) varies per pixel. The
 * pearl's centre is at position_mm in the world frame. Pixel values are radiance in the units
 * of the lights' power (irradiance on a surface facing the light), linear sRGB: a white
 * Lambertian surface facing a light of power P gives P/π. */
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
	/* The Monte Carlo subsurface BRDF table (issue 4): render_blur.mc_table, see below. */
	RENDER_BLUR_MONTE_CARLO_TABLE,
};

struct subsurface_mc_table;

/* Layered blur: sum over i = 1..layers of w_i × tint_i × Beckmann lobe of width
 * m_i = m (1 + growth i), w_i ∝ decay^i with Σ w_i = strength, tint_i = albedo^(i/layers). */
struct render_blur {
	enum render_blur_model model;
	int layers;      /* N, 1..32 */
	double growth;   /* width growth per layer, >= 0 */
	double decay;    /* geometric weight ratio between layers, > 0 */
	double strength; /* Σ w_i, >= 0 */
	/* MONTE_CARLO_TABLE: the grey BRDF table of the stack (subsurface_mc.h; it must outlive
	 * the context; layers, growth, decay, strength are unused). The blur is
	 *   Σ_k P_k cos θ_l f_sub(θ_l, θ_v, φ) × light colour × √albedo,
	 * f_sub the table with the outer surface's single reflection removed (the highlight
	 * already holds it: render_mc_subsurface_brdf), resampled in render_prepare onto a
	 * (θ_l, θ_v, φ) grid read trilinearly, φ the azimuth of v from l's mirror direction.
	 * The tint √albedo is the layered model's mid-depth tint, albedo^(i/N) at i/N = 1/2. */
	const struct subsurface_mc_table *mc_table;
};

/* Pearl shapes, all star-shaped about the centre, in the pearl's own frame (z its axis):
 *   SPHERE   radius R = diameter/2;
 *   OVAL     prolate spheroid: semi-axes R, R, axis_ratio R along z (axis_ratio > 1);
 *   BUTTON   oblate spheroid: the same with axis_ratio < 1;
 *   DROP     the spheroid (any axis_ratio) tapered: r(u) = r_spheroid(u) (1 + taper u_z), u the
 *            unit direction, |taper| <= 0.3 (smooth and convex);
 *   BAROQUE  r(u) = R (1 + relief_amplitude n(1.5 u)), n the seeded value noise of
 *            render_noise.h in [−1, 1] (relief_seed), amplitude in [0, 0.25]. */
enum render_shape {
	RENDER_SHAPE_SPHERE,
	RENDER_SHAPE_OVAL,
	RENDER_SHAPE_BUTTON,
	RENDER_SHAPE_DROP,
	RENDER_SHAPE_BAROQUE,
};

struct render_pearl {
	double diameter_mm; /* the equator's diameter (perpendicular to the pearl's own z) */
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
	double blemish_radius_mm;          /* spot radius on the surface, > 0 (of directions
					    * within radius / a of the centre's, a the
					    * equator's radius: other shapes' spots follow
					    * the surface's size there) */
	double blemish_albedo;             /* dull grey albedo of a spot, in [0, 1] */
	uint64_t seed;                     /* texture (grain and spots) */
	/* Rotation from the pearl's own frame to the world frame (the camera frame for the
	 * orthographic camera; row-major, orthonormal): x_world = orientation · x_pearl. Shape
	 * and texture are attached to the pearl frame and turn together. */
	double orientation[3][3];
	enum render_shape shape;   /* default SPHERE */
	double axis_ratio;         /* OVAL, BUTTON, DROP: polar / equatorial radius; default 1 */
	double taper;              /* DROP: in [−0.3, 0.3] */
	double relief_amplitude;   /* BAROQUE: in [0, 0.25] */
	uint64_t relief_seed;      /* BAROQUE relief */
	/* The centre in the world frame, mm. For the orthographic camera x, y shift the pearl in
	 * the image plane (z does not matter). Default 0. */
	double position_mm[3];
};

enum render_camera_kind { RENDER_CAMERA_ORTHOGRAPHIC, RENDER_CAMERA_PINHOLE };

/* ORTHOGRAPHIC (the default): looking along −z at the image centre; the pearl's bounding
 * diameter (the diameter for a sphere; 2 × the largest radius the shape can reach otherwise)
 * spans fill × min(width, height) pixels, and the pearl sits at position_mm from the centre.
 * PINHOLE: a rig camera at position_mm looking at target_mm, image up along up (need not be
 * unit or exactly perpendicular), square pixels of sensor_width_mm / width, focal length
 * focal_length_mm; it must be outside the pearl's bounding sphere. */
struct render_camera {
	int width, height;
	double fill; /* (0, 1]; default 0.8; orthographic only */
	enum render_camera_kind kind;
	double focal_length_mm, sensor_width_mm; /* pinhole, > 0 */
	double position_mm[3], target_mm[3], up[3]; /* pinhole pose in the rig frame */
	/* added (issue 6): pinhole only, finite. Where the optical axis meets the image, in
	 * pixels from the image centre (x right, y down): the principal point sits at
	 * (width/2 + principal_offset_px[0], height/2 + principal_offset_px[1]). Default 0. A
	 * crop window (x0, y0, w, h) of a W-pixel-wide frame with pitch p renders as a w × h
	 * camera with sensor_width_mm = p w and offset (W/2 − x0 − w/2, H/2 − y0 − h/2). */
	double principal_offset_px[2];
};

enum render_light_kind { RENDER_LIGHT_DISTANT, RENDER_LIGHT_DISC };

/* DISTANT (the default): l = (sin EL cos AZ, sin EL sin AZ, cos EL) in the camera frame
 * (turned into the rig frame by the camera's pose for the pinhole camera); power is the
 * irradiance on a surface facing the light.
 * DISC: a small LED of radius_mm at position_mm (world frame) facing the pearl, shaded as a
 * point light at its centre: irradiance E = power cos θ / d², d the distance in mm (so power
 * is the irradiance at 1 mm, i.e. an intensity in irradiance × mm²); its size widens the
 * highlight (see render.c). The luminous body (interference) is driven by the irradiance at
 * the pearl's centre, power / d_centre². az_deg and el_deg are unused. */
struct render_light {
	double az_deg; /* around the camera axis: 0 image right, 90 image up */
	double el_deg; /* from the camera axis: 0 light from the camera */
	double power;  /* >= 0; see above */
	struct illuminant spectrum;
	enum render_light_kind kind;
	double position_mm[3]; /* DISC */
	double radius_mm;      /* DISC, >= 0 (0: a point light) */
};

enum render_surroundings_kind {
	RENDER_SURROUNDINGS_UNIFORM,
	RENDER_SURROUNDINGS_GRADIENT,
	RENDER_SURROUNDINGS_IMAGE,
};

/* The enclosure seen in the mirror, radiance in the reflected direction r (world frame),
 * linear RGB, >= 0: UNIFORM top_rgb; GRADIENT a vertical gradient in r_y,
 * L = bottom + (top − bottom)(r_y + 1)/2; IMAGE a lat-long environment `image` (3 channels,
 * linear, e.g. from image_read_hdr or image_read_pfm; it must outlive the context), sampled
 * bilinearly (wrapping in azimuth, clamped at the poles) at
 *   u = 0.5 + atan2(r_x, −r_z)/(2π)   (column: u × width; the image centre column looks along
 *                                      −z, away from the camera; u = 0.75 is +x, image right;
 *                                      the edges u = 0, 1 look back toward the camera, +z),
 *   v = acos(r_y)/π                   (row: v × height; the top row is +y, up).
 * Pixel centres are at (column + 0.5, row + 0.5). */
struct render_surroundings {
	enum render_surroundings_kind kind;
	double bottom_rgb[3];
	double top_rgb[3];
	const struct image *image; /* IMAGE */
};

struct render_scene {
	struct render_pearl pearl;
	struct render_camera camera;
	int light_count; /* 0..RENDER_MAX_LIGHTS */
	struct render_light lights[RENDER_MAX_LIGHTS];
	struct render_surroundings surroundings;
	struct render_blur blur;
	unsigned mask; /* RENDER_MASK bits to compute */
	unsigned flags; /* RENDER_FLAG_* (0 by default) */
	struct render_colour_cache *colour_cache; /* NULL by default: below */
};

/* The lights' colours under the nacre tables — each light's colour weights and both tables
 * reduced to linear sRGB, the costliest part of render_prepare and independent of the
 * geometry, roughness and strengths — kept for the next contexts of the same lights and
 * tables (the fitter's, which prepares thousands of contexts a pearl). A scene's
 * colour_cache is read and filled by render_prepare, with the same results as without it.
 * A cache is one thread's at a time, and holds while the tables it has seen are neither
 * changed nor freed. */
struct render_colour_cache;
int render_colour_cache_new(struct render_colour_cache **cache); /* 0 or -ENOMEM */
void render_colour_cache_free(struct render_colour_cache *cache);

/* A hard silhouette: coverage 1 where the pixel centre's ray hits the pearl, else 0 (no
 * analytic coverage, no supersampling of the outline). */
#define RENDER_FLAG_HARD_EDGE (1u << 0)
/* The highlight without its interference tint: the tint's luminance Y(θ_d) times the
 * light's white, so the highlight keeps its energy (in Y) and loses its hue. */
#define RENDER_FLAG_UNTINTED_HIGHLIGHT (1u << 1)
/* The texture replaced by its pixel average, for features below the pixel scale: no bump, no
 * spots, the grain sheen at its mean (grain_sheen / 2, the noise having mean 0). */
#define RENDER_FLAG_MEAN_TEXTURE (1u << 2)

/* The paper's three appearance controls, each in [0, 1]. */
struct render_controls {
	double depth;  /* 深み感 */
	double luster; /* 輝き感 */
	double grain;  /* きめ感 */
};

/* Defaults: 8 mm white sphere (body 0.9, 0.88, 0.84; axis_ratio 1, taper and relief 0,
 * relief_seed 1, at the origin), tables NULL (the caller sets them), one distant D65 light of
 * power 1 at AZ 45°, EL 30°, an orthographic 256 × 256 camera at fill 0.8 (pinhole fields
 * preset to a 50 mm lens, 36 mm sensor, at (0, 0, 500) mm looking at the origin, y up), a dim
 * grey uniform enclosure, identity orientation, every component, and controls
 * (0.5, 0.5, 0.5) applied. */
void render_scene_default(struct render_scene *scene);
void render_blur_default(struct render_blur *blur);

/* The mapping of the controls onto these parameters: core/render_controls.h. */

/* Rotation matrix for a turn of angle_deg about axis (need not be unit). */
void render_rotation_axis_angle(const double axis[3], double angle_deg, double r[3][3]);

struct render_context; /* opaque: every per-render table, allocated once */

/* Validate the scene and precompute the lookup tables. Returns 0, -EINVAL (a bad parameter,
 * tables missing), -EOPNOTSUPP (the Monte Carlo blur without a table), -ENOMEM. */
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
/* Allocate the composite alone: the masked components are still computed and summed into it,
 * but not stored (a camera needs only the composite). Returns 0, -ENOMEM. */
int render_output_init_composite(struct render_output *out, const struct render_scene *scene);
void render_output_free(struct render_output *out);

/* Render every masked component. Deterministic whatever the thread count. A masked
 * component whose image is empty is computed for the composite but not stored. Returns 0, or
 * -EINVAL when out does not match the context (an image of the wrong size, no composite when
 * the mask asks for it). */
int render_components(const struct render_context *ctx, struct render_output *out);

/* Shade one surface point for an arbitrary view direction, exactly as a pixel is shaded:
 * point is the geometric normal (a unit vector in the world frame: the camera frame for the
 * orthographic camera) of the point centre + R point of a sphere of the pearl's diameter
 * (which disc lights see), view a unit vector toward the viewer. out[c] is each component's
 * radiance (0 for masked-off ones). */
void render_shade(const struct render_context *ctx, const double point[3], const double view[3],
		  double out[RENDER_COMPONENT_COUNT][3]);

/* The physics pieces the lookup tables are built from (double precision references).
 * Beckmann D(δ) = exp(−tan²δ/m²)/(π m² cos⁴δ), normalised so ∫ D cos δ dω = 1. */
double render_beckmann_d(double cos_delta, double m);
/* Smith masking for Beckmann, Walter et al. 2007 rational approximation (their eq. 27). */
double render_beckmann_g1(double cos_theta, double m);

/* added (issue 6): the blemish spots as the renderer places them (unless
 * RENDER_FLAG_MEAN_TEXTURE): lround(density × π d²) spots of blemish_radius_mm, centred
 * uniformly on the pearl (unit vectors in the pearl's own frame, seeded by pearl->seed; the
 * spot lies on the surface about the point in that direction, whatever the shape).
 * render_blemish_count returns the count or -EINVAL (a density the renderer refuses);
 * render_blemish_centres writes the first min(count, max) centres and returns the count, or
 * -EINVAL. */
int render_blemish_count(const struct render_pearl *pearl);
int render_blemish_centres(const struct render_pearl *pearl, int max, double (*centres)[3]);

/* added (issue 6): the camera's pixels as surface samples, and the shading of samples, so a
 * fit can sample the geometry once and shade it many times (and shade only some lights).
 * A sample is a pixel render_components shades: its coverage (the composite's alpha) and the
 * surface point it is shaded at, exactly as render_components finds them. */
struct render_sample {
	int x, y;          /* the pixel */
	float coverage;    /* (0, 1] */
	float pos_mm[3];   /* the point relative to the pearl's centre, world frame */
	float normal[3];   /* unit outward normal, world frame (a caller may tilt it) */
	float tex[3];      /* the pearl-frame texture point */
	float view[3];     /* unit vector toward the camera */
};

/* Every covered pixel of the (PINHOLE) camera, row by row: *samples from malloc (free()), NULL
 * when there are none. Returns 0, -EOPNOTSUPP (an orthographic camera), -ENOMEM. */
int render_samples(const struct render_context *ctx, struct render_sample **samples,
		   int *count);
/* The pixels px[i] = (x, y) of the PINHOLE camera as render_samples gives them (coverage and
 * the hit shaded), or coverage 0 (and the rest zero but x, y) where render_components leaves
 * the pixel empty or it is outside the image. Returns the number covered, -EOPNOTSUPP
 * (orthographic), -EINVAL. */
int render_samples_pixels(const struct render_context *ctx, int count, const int (*px)[2],
			  struct render_sample *out);
/* Shade samples with the lights in light_mask (bit k: scene light k) as if the scene held
 * those lights alone (the luminous body too is driven by them alone): out[i][component][c] is
 * what render_components gives component c of sample i's pixel (the composite is their sum),
 * bit for bit, when light_mask holds every light and the samples are render_samples'. Only
 * the components in the scene's mask are written. The normal is used as given (texture
 * bump, spots and sheen apply on top as in the scene). Returns 0, -EINVAL, -ENOMEM. */
int render_shade_samples(const struct render_context *ctx, const struct render_sample *samples,
			 int count, unsigned light_mask, float (*out)[RENDER_COMPONENT_COUNT][3]);

/* added (issue 6): the highlight and the blur of fixed samples shaded at many roughnesses, as
 * a fit shades them. render_specular_terms keeps what the samples and the lights in
 * light_mask fix (each light's direction, distance and disc size at each sample, the half
 * vector's angles); render_shade_specular adds what the context's roughness, blur and nacre
 * tables make of them: out[i][RENDER_HIGHLIGHT] and out[i][RENDER_BLUR] as
 * render_shade_samples(ctx, samples, count, light_mask, out) gives them, bit for bit (0 when
 * not in ctx's mask; the other components are not written), for any context whose scene
 * differs from the terms' context in pearl.roughness_m, pearl.body_rgb, pearl.tables, blur
 * and mask alone. Not for a pearl with grain or spots (RENDER_FLAG_MEAN_TEXTURE takes them
 * away) or the Monte Carlo blur: -EOPNOTSUPP. Else 0, -EINVAL, -ENOMEM. */
struct render_specular_terms;
int render_specular_terms(const struct render_context *ctx, const struct render_sample *samples,
			  int count, unsigned light_mask, struct render_specular_terms **out);
int render_shade_specular(const struct render_context *ctx, const struct render_specular_terms *t,
			  float (*out)[RENDER_COMPONENT_COUNT][3]);
/* As render_shade_specular, into out[i][0] (the highlight) and out[i][1] (the blur) alone:
 * the same values in a sixth of the memory, for a caller that takes nothing else. */
int render_shade_specular_pair(const struct render_context *ctx,
			       const struct render_specular_terms *t, float (*out)[2][3]);
/* The terms' lobes of sample i widened as by a Gaussian spread of its normal of variance
 * var_rad2[i] (rad², the two tangent axes summed) over the sample's footprint: m'² = m² +
 * var for the highlight and for the blur's narrowest lobe (the disc's widening is added to).
 * A pixel's box average of the highlight where its normal curves within the pixel, without
 * sub-samples. 0, -EINVAL. */
int render_specular_terms_widen(struct render_specular_terms *t, const float *var_rad2);
void render_specular_terms_free(struct render_specular_terms *t);
/* ctx made over for a scene that differs from the one it was prepared for in
 * pearl.roughness_m, pearl.body_rgb, blur (layered) and mask alone: only the lobes' tables
 * are made again, and ctx is then what render_prepare(scene) would give. 0, -EINVAL (the
 * scene), -EOPNOTSUPP (the Monte Carlo blur), -ENOMEM (ctx is then only fit to be freed). */
int render_context_respecular(struct render_context *ctx, const struct render_scene *scene);

/* The Monte Carlo table's BRDF without the outer surface's single reflection: per bin, the
 * table minus the bin mean (cosine weighted, sub × sub samples) of the single rough interface
 * air → aragonite as the VISIBLE-facet tracer sees it, F D G1(l) / (4 cos θ_l cos θ_v)
 * (subsurface_mc.h), m = √2 σ, F unpolarised; clamped at 0. out has the table's cell count.
 * Returns 0, -EINVAL (σ too small for the single reflection to be binned: √2 σ < 0.005). */
int render_mc_subsurface_brdf(const struct subsurface_mc_table *table, int sub, double *out);

#endif
