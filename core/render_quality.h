/* Every knob that trades rendering speed for accuracy, in one place, and what it takes to
 * render a scene at a given setting: the speed–accuracy chart measures these, and
 * `pearlrig render --tolerance` picks the cheapest setting that meets a ΔE2000 tolerance. */
#ifndef PEARLRIG_RENDER_QUALITY_H
#define PEARLRIG_RENDER_QUALITY_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "nacre.h"
#include "render.h"
#include "subsurface_mc.h"

enum interference_mode {
	INTERFERENCE_PARTIAL,    /* the nacre's own thickness disorder (physical, default) */
	INTERFERENCE_COHERENT,   /* no disorder: a perfectly periodic stack */
	INTERFERENCE_INCOHERENT, /* intensities add: no interference colour at all */
};

enum blur_method { BLUR_METHOD_LAYERED, BLUR_METHOD_MC, BLUR_METHOD_OFF };

struct render_quality {
	double wavelength_step_nm;  /* nacre table spectral sampling, 380..780 nm */
	int table_angles;           /* nacre table rows over 0..90° */
	int periods;                /* nacre periods modelled (at most the nacre's own) */
	int disorder_samples;       /* partial coherence realisations */
	enum interference_mode interference;
	enum blur_method blur;
	int blur_layers;            /* layered: lobes summed */
	uint64_t mc_samples;        /* mc: paths per incidence angle */
	int antialias;              /* analytic silhouette coverage (0: hard edge) */
	int texture;                /* grain and blemishes (0: skipped) */
	int coherent_tint;          /* the highlight's interference tint (0: untinted) */
	/* Added (issue 4, --tolerance): */
	int supersample;            /* s × s rays per pixel, box filtered; 1 = the renderer's own */
	int blur_fitted;            /* layered: growth, decay, strength fitted (blur_layered_fit) to
				     * the scene's MC table of mc_samples paths, surface reflection
				     * removed; 0: the scene's own (artistic) parameters */
};

/* periods: 0 (default and reference) means the nacre's own; otherwise min(periods, own). The
 * Monte Carlo table simulates min(RENDER_QUALITY_MC_PERIODS, periods) periods, σ = m/√2. */
#define RENDER_QUALITY_MC_PERIODS 10

/* The defaults `pearlrig render` uses without --tolerance. */
void render_quality_default(struct render_quality *q);
/* The converged reference the chart and the tolerance search measure against. */
void render_quality_reference(struct render_quality *q);

const char *interference_mode_name(enum interference_mode m);
const char *blur_method_name(enum blur_method b);
/* Parse "layered", "mc", "off". Returns 0 or -EINVAL. */
int blur_method_from_name(const char *name, enum blur_method *b);

/* What a render at a quality needs, owned: the tables, the MC table, and the scene set up to
 * use them (scene.pearl.tables and scene.blur.mc_table point into this struct: do not move it
 * while the scene is in use). */
struct render_quality_setup {
	struct render_quality quality;
	struct nacre nacre;           /* the nacre as modelled (periods cut) */
	struct nacre_tables tables;
	struct subsurface_mc_table mc;
	int have_mc;
	struct render_scene scene;
};

/* Build or load (cache_dir, may be NULL) everything q needs for this nacre and scene, and set
 * the scene up: blur off drops the blur from the mask; texture 0 sets RENDER_FLAG_MEAN_TEXTURE
 * (the texture's pixel average: what a sub-pixel texture comes to); coherent_tint 0 sets RENDER_FLAG_UNTINTED_HIGHLIGHT; antialias 0
 * RENDER_FLAG_HARD_EDGE. Returns 0, -EINVAL, -ENOMEM, -EIO (the blur fit failed). */
int render_quality_prepare(const struct render_quality *q, const struct nacre *nacre,
			   const struct render_scene *scene, const char *cache_dir,
			   struct render_quality_setup *s);
void render_quality_setup_free(struct render_quality_setup *s);

/* The composite (4 channels, alpha = coverage) at the scene's camera size, rendered at
 * supersample × the size and box filtered (colour premultiplied by alpha while averaging).
 * out is allocated. Returns 0 or negative errno. */
int render_quality_render(const struct render_quality_setup *s, struct image *out);

/* Error of a composite against a reference composite of the same size, over the pearl's
 * pixels (reference alpha > 0.5): both are taken as the pearl over black (colour × alpha),
 * scaled by exposure, linear sRGB → XYZ → CIELAB (D65 white) → ΔE2000. */
struct render_quality_error {
	double mean, p95;
	int pixels;
};

/* The fixed exposure the errors are measured at: the reference pearl's mean Y (over its
 * pixels, colour × alpha) becomes 0.5. 1 when the reference is black. */
double render_quality_exposure(const struct image *ref);
int render_quality_error(const struct image *img, const struct image *ref, double exposure,
			 struct render_quality_error *e);

/* Predicted cost of q for this scene, seconds on this 2-core machine from cold: the nacre
 * tables, the MC table and the blur fit when q uses them (cached after the first time), and
 * one frame. */
double render_quality_cost(const struct render_quality *q, const struct nacre *nacre,
			   const struct render_scene *scene);

/* The pearl's diameter in pixels in the scene's image (approximate for pinhole cameras). */
double render_quality_pearl_px(const struct render_scene *scene);

/* --- The tolerance search (pearlrig render --tolerance). ---
 * Knobs and their ladders, cheapest first (the last level is the reference's):
 *   wavelength step 20 10 5 2 nm; table angles 12 23 46 91; periods P/8 P/4 P/2 P; disorder
 *   samples 8 16 32 64 128; interference incoherent coherent partial; blur off, layered fitted
 *   (3, 6 lobes, to an MC table of ref/20 paths), mc ref/10, ref/3, ref paths; texture off on;
 *   coherent tint off on; supersample 1 2 4. Antialiasing stays on (its cost is nil and the
 *   silhouette always shows in a composite).
 * Every level is measured by rendering a proxy of the scene — the same scene with the image
 * scaled so the pearl spans min(its size, RENDER_QUALITY_PROXY_PX) pixels — against the same
 * proxy with that knob at its reference level and the others at their defaults (the texture,
 * tint and supersample knobs against 4 × 4 supersampling, so their errors are those of the
 * pixel footprint; above the proxy's size they are taken from it). The errors of the knobs are
 * taken to add in quadrature (mean and p95 alike: the knobs' errors fall on different pixels
 * and colour directions, so plain sums overstate them several times over), and the tolerance
 * is split equally between the K = RENDER_QUALITY_KNOBS knobs: each takes its cheapest level
 * whose mean and p95 are both within tol / √K, so the predicted root sum of squares is within
 * tol and a looser tolerance never raises a knob (nor the cost). With verify, the chosen configuration is rendered at the
 * proxy against the full reference; if its mean or p95 exceeds the tolerance the shares are
 * halved (twice), then the reference itself is chosen (met = 0). The knobs' level ladders and
 * errors are in struct render_quality_ladder (printed by --explain). */
#define RENDER_QUALITY_PROXY_PX 96
#define RENDER_QUALITY_KNOBS 9
#define RENDER_QUALITY_MAX_LEVELS 6

struct render_quality_level {
	double mean, p95;  /* measured against the knob's reference level */
	double cost_s;     /* the cost of the default configuration with this level */
};

struct render_quality_ladder {
	struct render_quality reference;
	int proxy_width, proxy_height;
	double pearl_px, proxy_pearl_px;
	int levels[RENDER_QUALITY_KNOBS];
	struct render_quality_level level[RENDER_QUALITY_KNOBS][RENDER_QUALITY_MAX_LEVELS];
};

struct render_quality_choice {
	struct render_quality quality;
	int level[RENDER_QUALITY_KNOBS];
	double predicted_mean, predicted_p95;
	double measured_mean, measured_p95; /* NAN when not verified */
	double cost_s;
	int steps;     /* share halvings needed (0: the first choice passed) */
	int met;       /* 0: the tolerance could not be met; the reference is chosen */
};

/* The knob's name ("wavelength", ...) and the name of a level ("5 nm", ...) into buf. */
const char *render_quality_knob_name(int knob);
void render_quality_level_name(int knob, int level, const struct render_quality *ref,
			       const struct nacre *nacre, char *buf, size_t len);
/* Set knob's level in q (the reference gives the MC path counts, the nacre the periods). */
void render_quality_set_level(struct render_quality *q, int knob, int level,
			      const struct render_quality *ref, const struct nacre *nacre);

/* Measure every level (reference: the reference quality, e.g. render_quality_reference's).
 * explain: the measurements are printed there when not NULL. */
int render_quality_ladder_measure(const struct nacre *nacre, const struct render_scene *scene,
				  const struct render_quality *reference, const char *cache_dir,
				  FILE *explain, struct render_quality_ladder *ladder);

/* The walk for one tolerance (ΔE2000, > 0). verify: as above (renders; else the choice is
 * the prediction). Returns 0 or negative errno. */
int render_quality_pick(const struct render_quality_ladder *ladder, double tolerance,
			const struct nacre *nacre, const struct render_scene *scene,
			const char *cache_dir, int verify, FILE *explain,
			struct render_quality_choice *choice);

/* Measure q against the reference at the ladder's proxy (or at the scene's own size when
 * ladder is NULL). */
int render_quality_measure(const struct render_quality *q, const struct render_quality *reference,
			   const struct nacre *nacre, const struct render_scene *scene,
			   const struct render_quality_ladder *ladder, const char *cache_dir,
			   struct render_quality_error *e);

#endif
