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
	/* where the work came from (the chart tells cold builds from cache loads by these) */
	enum nacre_tables_source tables_source;
	enum subsurface_mc_source mc_source; /* when have_mc */
	int fit_built;                       /* the layered fit was run, not loaded */
};

/* The one definition of what q asks of the tables and of the Monte Carlo table, shared by
 * render_quality_prepare and whoever times or caches them (bench/chart.c): the nacre as
 * modelled (periods cut) and its table spec; returns 0 or -EINVAL. */
int render_quality_table_spec(const struct render_quality *q, const struct nacre *nacre,
			      struct nacre *modelled, struct nacre_table_spec *spec);
/* Whether q needs a Monte Carlo table (the MC blur, or the layered blur fitted to one), and its
 * parameters for this nacre (as given, uncut) and scene (the roughness). */
int render_quality_uses_mc(const struct render_quality *q);
void render_quality_mc_params(const struct render_quality *q, const struct nacre *nacre,
			      const struct render_scene *scene, struct subsurface_mc_params *p);
/* The layered blur's growth, decay and strength fitted (blur_layered_fit, 300 evaluations) to
 * mc with the surface's single reflection removed, starting from the scene's own blur; cached
 * in cache_dir (may be NULL). *built: 1 when fitted, 0 when loaded. Sets blur's model,
 * layers and the fitted parameters. Returns 0 or negative errno. */
int render_quality_fit_layered(const struct subsurface_mc_table *mc,
			       const struct render_scene *scene, int layers, const char *cache_dir,
			       struct render_blur *blur, int *built);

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
 * proxy with that knob at its reference level and the others at their defaults but for
 * supersampling, which is the reference's 4 × 4 (so a knob's error is its own, not the pixel
 * footprint's, which the supersample knob carries; the Monte Carlo blur's noise shows twice
 * as large at 1 × 1). The footprint knobs (texture, tint, supersample), whose errors depend
 * on the pearl's size in pixels, are measured at the scene's own size instead (scaled down
 * only where the pearl spans more than RENDER_QUALITY_VERIFY_PX pixels): at 96 px a 410 px
 * pearl's 1 × 1 sampling looks far worse than it is. The errors of the knobs are
 * predicted to add in quadrature (mean and p95 alike: the knobs' errors fall on different
 * pixels and colour directions, so plain sums overstate them several times over). The pick
 * takes, over every combination of levels, the cheapest (render_quality_cost) whose predicted
 * mean and p95 are within a budget, first the tolerance itself. With verify, that combination
 * is rendered against the reference at the scene's own size (scaled down only where the pearl
 * spans more than RENDER_QUALITY_VERIFY_PX pixels: a proxy's errors are not the scene's, and
 * choices verified at 96 px came out 2-4 % over at 410 px), and the measurement recalibrates
 * the prediction: the next budget is 0.9 · tol · min(predicted / measured) over mean and p95 —
 * tighter after a miss, looser after a pass with room to spare (at most 6 renders). Then a
 * greedy descent from the cheapest combination that passed renders its neighbours one level
 * down on one knob that are at least 5 % cheaper, cheapest first, and moves to the first that
 * passes, until none does (at most 16 renders in all). If nothing passes, the reference itself is chosen (met = 0). The
 * knobs' level ladders and errors are in struct render_quality_ladder (printed by
 * --explain). */
#define RENDER_QUALITY_PROXY_PX 96
#define RENDER_QUALITY_VERIFY_PX 512
#define RENDER_QUALITY_KNOBS 9
#define RENDER_QUALITY_MAX_LEVELS 6

struct render_quality_level {
	double mean, p95;  /* measured against the knob's reference level */
	double cost_s;     /* the cost of the default configuration with this level */
};

struct render_quality_ladder {
	struct render_quality reference;
	int proxy_width, proxy_height;   /* where the table and blur knobs are measured */
	int verify_width, verify_height; /* the footprint knobs, and the verification */
	double pearl_px, proxy_pearl_px;
	int levels[RENDER_QUALITY_KNOBS];
	struct render_quality_level level[RENDER_QUALITY_KNOBS][RENDER_QUALITY_MAX_LEVELS];
};

struct render_quality_choice {
	struct render_quality quality;
	int level[RENDER_QUALITY_KNOBS];
	double predicted_mean, predicted_p95;
	double measured_mean, measured_p95; /* at the verification size; NAN when not verified */
	double cost_s;
	int steps;     /* verification renders before the chosen one (0: the first) */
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

/* The configuration of a combination of levels (the others from render_quality_default),
 * and its predicted mean and p95: the root sum of squares of the levels' errors. */
void render_quality_of_levels(const struct render_quality_ladder *ladder, const int *level,
			      const struct nacre *nacre, struct render_quality *q);
void render_quality_predict(const struct render_quality_ladder *ladder, const int *level,
			    double *mean, double *p95);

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
