/* How well a capture plan lets the grader recover what grades depend on (issue 7): the Fisher
 * information of the frames about a pearl's parameters, its Cramér–Rao bound with the nuisance
 * parameters marginalised, and the expected grade accuracy, over a population of pearls.
 *
 * Light transport is linear in the lights, so a pattern's frame is Σ_l drive_l × basis_l, the
 * basis images being one render per LED at full drive (core/light_basis.h makes them, with the
 * derivative images D_lp = ∂basis_l/∂θ_p). With g_k the frame value per unit radiance of
 * pattern k (exposure × responsivity), the frame value of entry i (a pixel's colour channel)
 * is v_ki = g_k Σ_l d_kl B_li, its variance var_ki = a v_ki + b_k (shot noise a = gain / full
 * well, read noise, dark current and quantisation in b_k), and
 *
 *   F = Σ_k Σ_i w J_ki J_kiᵀ / var_ki,   J_kip = g_k Σ_l d_kl D_lip           (Gaussian FIM)
 *
 * w the number of sensor pixels an entry stands for (the basis is rendered downsampled). A
 * plan evaluation never touches pixels: per pearl it keeps the Gram blocks
 * G[l][l'][p][q] = Σ_i w D_lip D_l'iq, the brightness weights β[l][m][p] = Σ_i D_lip² B_mi /
 * Σ_i D_lip² (how bright LED m is where D_lp is large) and, per LED and parameter, the
 * one-LED information matrices h_l(t) = Σ_i w D_li D_liᵀ / (t B_li / peak_l + b) tabulated
 * over the shot-noise level t. A pattern's variance is taken, where LED l's derivatives
 * matter for parameter p, as proportional to LED l's own image: Σ_m d_m B_mi ≈ κ_lp B_li
 * with κ_lp = Σ_m d_m β[l][m][p] / β[l][l][p], so var_i ≈ a g κ_lp B_li + b, t_lp =
 * a g κ_lp peak_l, and
 *
 *   F ≈ Σ_k [ Σ_l g² d_l² (h_l,pq(t_lp) + h_l,pq(t_lq)) / 2          (each LED with itself)
 *           + Σ_{l≠l'} g² d_l d_l' G[l][l'][p][q] √(r_lp r_l'q) ]  (pairs; r_lp = h_lpp /
 *                                                                    G[l][l][p][p])
 *
 * For a pattern of one LED this is exact up to the table's interpolation (and the dark
 * current's variance, below 10⁻³ of the read noise's, taken at exposure 0); with several LEDs
 * it is exact when their images are proportional where the derivatives are large (on the
 * test's pearl the bounds come out 3–11 % narrow under two to four LEDs). Without the
 * tables (hvar NULL) the variance is taken at the D²-weighted mean brightness, V_lp =
 * a g Σ_m d_m β[l][m][p] + b and F_pq ≈ Σ g² d_l d_l' G[l][l'][p][q] / √(V_lp V_l'q): its
 * one-LED diagonal never exceeds the exact sum (Jensen: 1/x is convex), but the bound on a
 * highlight's roughness comes out 20–30 % wide (tests/core/test_plan_fisher.c).
 * plan_fisher_pattern_exact computes the per-pixel sum from kept images for tests and checks.
 *
 * The bound is Bayesian (van Trees): the population's spread of each parameter is a Gaussian
 * prior of precision 1/σ²_prior added to F, so a plan that cannot see a parameter gets the
 * population's spread back, not infinity. CRB = (F + Λ_prior)⁻¹, graded block. */
#ifndef PEARLRIG_PLAN_FISHER_H
#define PEARLRIG_PLAN_FISHER_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define PLAN_MAX_LEDS 64
#define PLAN_MAX_PATTERNS 16
/* the grid of shot-noise levels the variance tables are kept at (plan_pearl.hvar) */
#define PLAN_HV_COUNT 24
/* the entries per table row (plan_pearl.hvar): P, then the row's pair weight */
#define PLAN_HV_ROW (PLAN_PARAM_COUNT + 1)

/* The parameters of one pearl the Fisher information is over. The first PLAN_GRADED are
 * graded (luster from ln m, surface from the blemish density); the rest are nuisance
 * parameters the grader fits too and the bound marginalises. */
enum plan_param {
	PLAN_LN_ROUGHNESS,          /* ln of the outer surface's Beckmann m */
	PLAN_BLEMISH_DENSITY,       /* spots per mm² (the image's secant: see light_basis.h) */
	PLAN_ALBEDO_R,              /* body_rgb, linear */
	PLAN_ALBEDO_G,
	PLAN_ALBEDO_B,
	PLAN_INTERFERENCE_STRENGTH,
	PLAN_ARAGONITE_NM,
	PLAN_BLUR_STRENGTH,
	PLAN_BLUR_GROWTH,
	PLAN_PARAM_COUNT
};
#define PLAN_GRADED 2

const char *plan_param_name(enum plan_param p); /* "ln_roughness", ... */

/* What plan evaluation keeps of one pearl (made by light_basis_compute or, in tests, by
 * hand). Arrays from malloc, freed by plan_pearl_free. */
struct plan_pearl {
	int led_count;              /* L */
	double *gram;               /* [L][L][P][P], P = PLAN_PARAM_COUNT, symmetric */
	double *beta;               /* [L][L][P]: brightness of LED m where D_l·p is large */
	/* [L][P][PLAN_HV_COUNT][PLAN_HV_ROW] (plan_hvar_len): row p of LED l at grid level k,
	 * q_l,pq(t_k) = (t_k + hv_b) Σ_i w D_lpi D_lqi / (t_k x_li + hv_b) for q < P, x_li =
	 * B_li / peak_l: the information of LED l alone at shot-noise level t (the variance per
	 * unit g at its brightest entry), times t + b so that it varies slowly in log t (it tends
	 * to Σ w D D / x as t → ∞); then at q = P the row's diagonal over the Gram block's,
	 * q_l,pp(t_k) / G[l][l][p][p] (0 where G is 0): the pair weight's r_lp. A row's levels
	 * are adjacent (an evaluation reads two neighbouring levels of each row). NULL = use β
	 * alone */
	double *hvar;
	double hv_b;                /* the fixed variance the tables were made with */
	double peak[PLAN_MAX_LEDS]; /* largest entry of each basis image (radiance) */
	/* Saturation: the entries that can be the brightest under some drive d >= 0 (those no
	 * other entry dominates under every LED), radiance per LED at full drive. */
	int sky_count;
	float *sky;                 /* [sky_count][L] */
	/* Optional (kept for exact checks): the basis and derivative images over n entries,
	 * each entry standing for `weight` sensor pixels. */
	int entry_count;
	double weight;
	float *basis;               /* [L][n] or NULL */
	float *deriv;               /* [L][P][n] or NULL */
	/* the truth the expected accuracy is scored at */
	double graded_value[PLAN_GRADED]; /* ln m, density per mm² */
	/* Optional: the exact (per-pixel, clipping) information of reference plans computed
	 * while the images were at hand (light_basis_options.exact_plans): [count][P][P] */
	int exact_count;
	double *exact_fisher;
};

void plan_pearl_free(struct plan_pearl *p);
/* The doubles in plan_pearl.hvar for L LEDs. */
size_t plan_hvar_len(int L);
/* The shot-noise level t_k of grid point k: t_0 = 0, then log-spaced 1e-11 .. 1. */
double plan_hv_level(int k);
/* A flat copy for message passing (MPI): plan_pearl_pack_size bytes; unpack allocates. The
 * kept images are not packed. Returns 0, -EINVAL (bad buffer), -ENOMEM. */
size_t plan_pearl_pack_size(const struct plan_pearl *p);
void plan_pearl_pack(const struct plan_pearl *p, void *buf);
int plan_pearl_unpack(const void *buf, size_t len, struct plan_pearl *p);

/* The camera's noise and response, per pattern the same (gain 1: with read noise referred to
 * the input, gain buys no signal-to-noise, only time would). */
struct plan_sensor {
	double frame_per_radiance_us; /* frame value (full scale 1) per radiance per µs */
	double noise_gain;            /* a: var = a v + b (gain / full well) */
	double read_var;              /* b's fixed part, frame units²: read noise + quantisation */
	double dark_var_per_us;       /* b's part growing with exposure: dark current */
	double saturation_level;      /* plans keep every frame value below this (margin) */
	double clip_level;            /* the sensor clips here (full scale 1); the exact sum
				       * drops entries at or above it */
};

/* A capture plan: K patterns, each a drive per LED in [0, 1] and an exposure. */
struct plan {
	int pattern_count;
	double drive[PLAN_MAX_PATTERNS][PLAN_MAX_LEDS];
	double exposure_us[PLAN_MAX_PATTERNS];
};

/* Sum buf[0..n) across processes in place (MPI_Allreduce); NULL in one process. */
typedef void (*plan_reduce_fn)(double *buf, size_t n, void *user);

struct plan_problem {
	int led_count;
	int pearl_count;
	const struct plan_pearl *pearls;
	struct plan_sensor sensor;
	double prior_sigma[PLAN_PARAM_COUNT]; /* population spread; 0 = no prior */
	/* the class width of each graded parameter (ln m; per mm²): the objective's units */
	double graded_scale[PLAN_GRADED];
	/* the pearls whose brightest entries bound the exposure (the population's brightest) */
	int sat_count;
	int sat_pearls[PLAN_MAX_LEDS];
	double settle_us;                     /* per pattern, counted in the capture time */
	/* this process evaluates pearls i with i % rank_count == rank (all ranks hold all
	 * pearls); reduce sums the per-pearl bounds σ [count][pearl_count][PLAN_GRADED]
	 * across ranks (each pearl's bound needs only its own Fisher matrix, so ranks exchange
	 * 2 numbers a pearl, not P²). */
	int rank, rank_count;
	plan_reduce_fn reduce;
	void *reduce_user;
	bool exact;                           /* use the per-pixel sum (kept images needed) */
	/* each LED's irradiance vector at the seat at full drive (pointing at the LED, any
	 * common unit) and the least direction share a plan must have (plan_directions.h: the
	 * grader's per-pixel tilt needs three independent directions; plan_search enforces it;
	 * 0 = no constraint, the default) */
	double irradiance[PLAN_MAX_LEDS][3];
	double min_direction_share;
};

/* Fill what a problem needs besides the pearls: ranks 0 of 1, no reduce, approximated. */
void plan_problem_init(struct plan_problem *pb);
/* Choose sat_pearls: for each LED the pearl with the brightest entry under it (distinct). */
void plan_problem_pick_saturation_pearls(struct plan_problem *pb);

/* One plan's merit. */
struct plan_eval {
	double objective;              /* mean over pearls of Σ_g σ_g / scale_g (lower is better) */
	double sigma_mean[PLAN_GRADED];/* mean over pearls of σ_g (CRB standard deviation) */
	double sigma_rms[PLAN_GRADED]; /* root mean square over pearls */
	double capture_us;             /* Σ exposure + settle */
	double direction_share;        /* plan_direction_share over pb->irradiance */
};

/* The brightest frame value of the saturation pearls (the entries that may not clip) under
 * the plan. */
double plan_peak_level(const struct plan_problem *pb, const struct plan *pl);

/* The exposure at which pattern `drive` brings the saturation pearls' brightest entry to the
 * saturation level (INFINITY when the drive lights nothing). */
double plan_pattern_exposure_cap_us(const struct plan_problem *pb, const double *drive);

/* The Fisher information of pattern `drive` at `exposure_us` for pearl i, added into
 * F[P][P]. */
void plan_fisher_pattern(const struct plan_problem *pb, int pearl, const double *drive,
			 double exposure_us, double *F);
/* The same by the exact per-pixel sum (needs the pearl's kept images); entries the sensor
 * clips (v >= clip_level) carry no information and are dropped. */
void plan_fisher_pattern_exact(const struct plan_problem *pb, int pearl, const double *drive,
			       double exposure_us, double *F);
/* The exact sum for one pearl's images: basis [L][n], deriv [L][P][n], each entry standing for
 * weight pixels. */
void plan_fisher_exact_images(const struct plan_sensor *s, int L, size_t n, double weight,
			      const float *basis, const float *deriv, const double *drive,
			      double exposure_us, double *F);

/* Marginal covariance of the graded parameters from an information matrix F[P][P] (prior
 * added here): cov[PLAN_GRADED][PLAN_GRADED], plan_crb_general's operations at the fixed
 * sizes (the same result). Returns 0 or -EDOM (not positive definite). */
int plan_crb(const struct plan_problem *pb, const double *F, double *cov);

/* General CRB of a Fisher matrix of size n: the block over the first g parameters of F⁻¹,
 * computed as the inverse of the Schur complement F_gg − F_gn F_nn⁻¹ F_ng (the nuisance
 * parameters marginalised). Returns 0 or -EDOM. */
int plan_crb_general(const double *F, int n, int g, double *cov);

/* Evaluate `count` plans (one reduce for all). per_pearl_sigma may be NULL, else
 * [count][pearl_count][PLAN_GRADED]. The batch's distinct patterns (the same drives and
 * exposure, bit for bit) are computed once per pearl and each plan sums its own in pattern
 * order, so a plan's result does not depend on what else is in the batch; the search's
 * candidates share all but one pattern with the plan they move from, and a pearl's blocks
 * stay in cache over the batch (one thread a pearl). Returns 0, -EINVAL (a plan out of
 * range), -ENOMEM. */
int plan_evaluate(const struct plan_problem *pb, const struct plan *plans, int count,
		  struct plan_eval *out, double *per_pearl_sigma);

/* The merit of given per-pearl information matrices F[pearl_count][P][P] (prior added),
 * e.g. a plan's exact_fisher; capture_us and direction_share are left 0. */
void plan_evaluate_fisher(const struct plan_problem *pb, const double *F, struct plan_eval *out,
			  double *per_pearl_sigma);

#endif
