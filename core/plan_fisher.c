/* Fisher information and Cramér–Rao bounds of capture plans (plan_fisher.h). */
#include "plan_fisher.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#include "plan_directions.h"

#define P PLAN_PARAM_COUNT

static const char *const param_names[P] = {
	[PLAN_LN_ROUGHNESS] = "ln_roughness",
	[PLAN_BLEMISH_DENSITY] = "blemish_density_per_mm2",
	[PLAN_ALBEDO_R] = "albedo_r",
	[PLAN_ALBEDO_G] = "albedo_g",
	[PLAN_ALBEDO_B] = "albedo_b",
	[PLAN_INTERFERENCE_STRENGTH] = "interference_strength",
	[PLAN_ARAGONITE_NM] = "aragonite_nm",
	[PLAN_BLUR_STRENGTH] = "blur_strength",
	[PLAN_BLUR_GROWTH] = "blur_growth",
};

double plan_hv_level(int k)
{
	return k <= 0 ? 0.0 : pow(10.0, -11.0 + 11.0 * (k - 1) / (PLAN_HV_COUNT - 2));
}

/* Where t falls on the grid: q(t) = q_k + (q_{k+1} − q_k) x, linear in t on [0, t_1], in
 * log t above, constant beyond the last point (q tends to a constant as t → ∞). */
static void hv_position(double t, int *k, double *x)
{
	const double t1 = 1e-11; /* plan_hv_level(1) */
	double u;

	if (!(t > 0)) {
		*k = 0;
		*x = 0;
	} else if (t <= t1) {
		*k = 0;
		*x = t / t1;
	} else {
		/* log10 t = ln t / ln 10 (log is the cheaper call) */
		u = (log(t) * (1 / M_LN10) + 11.0) * ((PLAN_HV_COUNT - 2) / 11.0) + 1;
		if (u >= PLAN_HV_COUNT - 1) {
			*k = PLAN_HV_COUNT - 2;
			*x = 1;
		} else {
			*k = (int)u;
			*x = u - *k;
		}
	}
}

const char *plan_param_name(enum plan_param p)
{
	return (unsigned)p < P ? param_names[p] : "unknown";
}

void plan_pearl_free(struct plan_pearl *p)
{
	free(p->gram);
	free(p->beta);
	free(p->hvar);
	free(p->sky);
	free(p->basis);
	free(p->deriv);
	free(p->exact_fisher);
	memset(p, 0, sizeof(*p));
}

/* ---- packing ------------------------------------------------------------------------------ */

#define PACK_MAGIC 0x706c616e70726c32ull /* "planprl2": the tables by row, with pair weights */

struct pack_header {
	uint64_t magic;
	int32_t led_count, sky_count, exact_count, has_hvar;
	double hv_b;
	double graded_value[PLAN_GRADED];
};

static size_t gram_len(int L)
{
	return (size_t)L * L * P * P;
}

size_t plan_hvar_len(int L)
{
	return (size_t)L * P * PLAN_HV_COUNT * PLAN_HV_ROW;
}

static size_t beta_len(int L)
{
	return (size_t)L * L * P;
}

size_t plan_pearl_pack_size(const struct plan_pearl *p)
{
	int L = p->led_count;

	return sizeof(struct pack_header) +
	       (gram_len(L) + beta_len(L) + (size_t)L + (size_t)p->exact_count * P * P +
		(p->hvar ? plan_hvar_len(L) : 0)) * sizeof(double) +
	       (size_t)p->sky_count * L * sizeof(float);
}

void plan_pearl_pack(const struct plan_pearl *p, void *buf)
{
	struct pack_header h = { .magic = PACK_MAGIC, .led_count = p->led_count,
				 .sky_count = p->sky_count, .exact_count = p->exact_count,
				 .has_hvar = p->hvar != NULL, .hv_b = p->hv_b };
	unsigned char *o = buf;
	int L = p->led_count;

	memcpy(h.graded_value, p->graded_value, sizeof(h.graded_value));
	memcpy(o, &h, sizeof(h));
	o += sizeof(h);
	memcpy(o, p->gram, gram_len(L) * sizeof(double));
	o += gram_len(L) * sizeof(double);
	memcpy(o, p->beta, beta_len(L) * sizeof(double));
	o += beta_len(L) * sizeof(double);
	memcpy(o, p->peak, (size_t)L * sizeof(double));
	o += (size_t)L * sizeof(double);
	if (p->exact_count)
		memcpy(o, p->exact_fisher, (size_t)p->exact_count * P * P * sizeof(double));
	o += (size_t)p->exact_count * P * P * sizeof(double);
	if (p->hvar) {
		memcpy(o, p->hvar, plan_hvar_len(L) * sizeof(double));
		o += plan_hvar_len(L) * sizeof(double);
	}
	if (p->sky_count)
		memcpy(o, p->sky, (size_t)p->sky_count * L * sizeof(float));
}

int plan_pearl_unpack(const void *buf, size_t len, struct plan_pearl *p)
{
	const unsigned char *in = buf;
	struct pack_header h;
	int L;

	memset(p, 0, sizeof(*p));
	if (len < sizeof(h))
		return -EINVAL;
	memcpy(&h, in, sizeof(h));
	in += sizeof(h);
	if (h.magic != PACK_MAGIC || h.led_count < 1 || h.led_count > PLAN_MAX_LEDS ||
	    h.sky_count < 0 || h.exact_count < 0 || h.exact_count > PLAN_MAX_PATTERNS)
		return -EINVAL;
	L = h.led_count;
	p->led_count = L;
	p->sky_count = h.sky_count;
	p->exact_count = h.exact_count;
	if (h.has_hvar) {
		p->hvar = malloc(plan_hvar_len(L) * sizeof(double));
		if (!p->hvar)
			return -ENOMEM;
	}
	if (plan_pearl_pack_size(p) != len) {
		free(p->hvar);
		memset(p, 0, sizeof(*p));
		return -EINVAL;
	}
	memcpy(p->graded_value, h.graded_value, sizeof(h.graded_value));
	p->gram = malloc(gram_len(L) * sizeof(double));
	p->beta = malloc(beta_len(L) * sizeof(double));
	p->sky = malloc((size_t)(h.sky_count ? h.sky_count : 1) * L * sizeof(float));
	p->exact_fisher = malloc((size_t)(h.exact_count ? h.exact_count : 1) * P * P *
				 sizeof(double));
	if (!p->gram || !p->beta || !p->sky || !p->exact_fisher) {
		plan_pearl_free(p);
		return -ENOMEM;
	}
	memcpy(p->gram, in, gram_len(L) * sizeof(double));
	in += gram_len(L) * sizeof(double);
	memcpy(p->beta, in, beta_len(L) * sizeof(double));
	in += beta_len(L) * sizeof(double);
	memcpy(p->peak, in, (size_t)L * sizeof(double));
	in += (size_t)L * sizeof(double);
	memcpy(p->exact_fisher, in, (size_t)h.exact_count * P * P * sizeof(double));
	in += (size_t)h.exact_count * P * P * sizeof(double);
	p->hv_b = h.hv_b;
	if (p->hvar) {
		memcpy(p->hvar, in, plan_hvar_len(L) * sizeof(double));
		in += plan_hvar_len(L) * sizeof(double);
	}
	if (h.sky_count)
		memcpy(p->sky, in, (size_t)h.sky_count * L * sizeof(float));
	return 0;
}

/* ---- the problem -------------------------------------------------------------------------- */

void plan_problem_init(struct plan_problem *pb)
{
	memset(pb, 0, sizeof(*pb));
	pb->rank = 0;
	pb->rank_count = 1;
	pb->graded_scale[0] = pb->graded_scale[1] = 1.0;
	pb->sensor.saturation_level = 0.9;
	pb->sensor.clip_level = 1.0;
}

void plan_problem_pick_saturation_pearls(struct plan_problem *pb)
{
	pb->sat_count = 0;
	for (int l = 0; l < pb->led_count && pb->sat_count < PLAN_MAX_LEDS; l++) {
		int best = -1;
		bool seen = false;

		for (int i = 0; i < pb->pearl_count; i++)
			if (best < 0 || pb->pearls[i].peak[l] > pb->pearls[best].peak[l])
				best = i;
		if (best < 0)
			continue;
		for (int s = 0; s < pb->sat_count; s++)
			seen |= pb->sat_pearls[s] == best;
		if (!seen)
			pb->sat_pearls[pb->sat_count++] = best;
	}
}

/* The brightest radiance of the saturation pearls under drive d (the dominant entries). */
static double brightest_radiance(const struct plan_problem *pb, const double *drive)
{
	int L = pb->led_count, on[PLAN_MAX_LEDS], n = 0;
	double best = 0;

	for (int l = 0; l < L; l++)
		if (drive[l] > 0)
			on[n++] = l;
	for (int s = 0; s < pb->sat_count; s++) {
		const struct plan_pearl *pp = &pb->pearls[pb->sat_pearls[s]];

		for (int j = 0; j < pp->sky_count; j++) {
			const float *e = pp->sky + (size_t)j * L;
			double v = 0;

			for (int t = 0; t < n; t++)
				v += drive[on[t]] * e[on[t]];
			if (v > best)
				best = v;
		}
	}
	return best;
}

double plan_pattern_exposure_cap_us(const struct plan_problem *pb, const double *drive)
{
	double r = brightest_radiance(pb, drive);

	if (!(r > 0))
		return INFINITY;
	return pb->sensor.saturation_level / (pb->sensor.frame_per_radiance_us * r);
}

/* ---- Fisher information --------------------------------------------------------------------- */

/* One pattern's information for one pearl into C[P][P] (overwritten, symmetric): the sum
 * described in plan_fisher.h. on[0..n) are the LEDs the pattern drives (drive > 0), in
 * order. No allocation; the loops run over contiguous rows of P. */
static void pattern_info(const struct plan_problem *pb, const struct plan_pearl *pp,
			 const int *on, int n, const double *drive, double exposure_us, double *C)
{
	const struct plan_sensor *s = &pb->sensor;
	int L = pb->led_count;
	double g = s->frame_per_radiance_us * exposure_us;
	double b = s->read_var + s->dark_var_per_us * exposure_us;
	double w[PLAN_MAX_LEDS][P];

	if (pp->hvar) {
		/* own: each LED with itself, M_l[r][q] = g² d_l² h_l,rq(t_lr) (row r of the table at
		 * parameter r's level), symmetrised at the end: (M + Mᵀ) / 2 is the average of
		 * h_pq(t_lp) and h_pq(t_lq); cross: Σ_t w_t[p] v_t[p][q] with v_t = Σ_{u>t}
		 * G[t][u] ∘ w_u (the (u, t) blocks are its transpose) */
		enum { R = PLAN_HV_ROW };
		double own[P * R] = { 0 }, cross[P * P] = { 0 };

		for (int t = 0; t < n; t++) {
			int l = on[t], k[P];
			const double *bl = pp->beta + (size_t)l * L * P;
			const double *tab = pp->hvar + (size_t)l * P * PLAN_HV_COUNT * R;
			double gd = g * drive[l], gd2 = gd * gd, kap[P], tl[P], x[P], inv[P], r2[P];

			/* per parameter: κ_lp = Σ_m d_m β[l][m][p] / β[l][l][p], t_lp = a g κ peak_l;
			 * with one LED on κ = d_l for every parameter */
			if (n == 1) {
				for (int p = 0; p < P; p++)
					kap[p] = drive[l];
			} else {
				for (int p = 0; p < P; p++)
					kap[p] = 0;
				for (int u = 0; u < n; u++) {
					const double *bu = bl + (size_t)on[u] * P;
					double du = drive[on[u]];

#pragma omp simd
					for (int p = 0; p < P; p++)
						kap[p] += du * bu[p];
				}
				for (int p = 0; p < P; p++) {
					double own_b = bl[(size_t)l * P + p];

					kap[p] = own_b > 0 ? kap[p] / own_b : drive[l];
				}
			}
			/* t_lr = a g κ_lr peak_l, where t_lr falls on the table's grid, 1 / (t_lr + b) */
			for (int r = 0; r < P; r++)
				tl[r] = s->noise_gain * g * kap[r] * pp->peak[l];
			for (int r = 0; r < (n > 1 ? P : 1); r++)
				hv_position(tl[r], &k[r], &x[r]);
			for (int r = n > 1 ? P : 1; r < P; r++) {
				k[r] = k[0];
				x[r] = x[0];
			}
#pragma omp simd
			for (int r = 0; r < P; r++)
				inv[r] = 1.0 / (tl[r] + pp->hv_b);
			/* row r at its level (the row's last entry, q_rr / G_rr, rides along) */
			for (int r = 0; r < P; r++) {
				const double *a0 = tab + ((size_t)r * PLAN_HV_COUNT + k[r]) * R, *a1 = a0 + R;
				double c = gd2 * inv[r], xr = x[r];

#pragma omp simd
				for (int q = 0; q < R; q++)
					own[r * R + q] += c * (a0[q] + (a1[q] - a0[q]) * xr);
				r2[r] = inv[r] * (a0[P] + (a1[P] - a0[P]) * xr);
			}
			/* its weight in the pairs with other LEDs: g d_l √(h_rr / G_rr) */
			if (n > 1)
				for (int r = 0; r < P; r++)
					w[t][r] = r2[r] > 0 ? gd * sqrt(r2[r]) : 0;
		}
		for (int t = 0; t + 1 < n; t++) {
			double v[P * P] = { 0 };

			for (int u = t + 1; u < n; u++) {
				const double *B = pp->gram + ((size_t)on[t] * L + on[u]) * P * P;
				const double *wu = w[u];

				for (int p = 0; p < P; p++)
#pragma omp simd
					for (int q = 0; q < P; q++)
						v[p * P + q] += B[p * P + q] * wu[q];
			}
			for (int p = 0; p < P; p++)
#pragma omp simd
				for (int q = 0; q < P; q++)
					cross[p * P + q] += w[t][p] * v[p * P + q];
		}
		for (int p = 0; p < P; p++)
			for (int q = p; q < P; q++)
				C[p * P + q] = C[q * P + p] = 0.5 * (own[p * R + q] + own[q * R + p]) +
							      cross[p * P + q] + cross[q * P + p];
		return;
	}
	memset(C, 0, P * P * sizeof(double));
	/* V_klp = a g Σ_m d_m β[l][m][p] + b;  w_lp = g d_l / √V_klp */
	for (int t = 0; t < n; t++) {
		int l = on[t];

		for (int p = 0; p < P; p++) {
			double m = 0, V;

			for (int u = 0; u < n; u++)
				m += drive[on[u]] * pp->beta[((size_t)l * L + on[u]) * P + p];
			V = s->noise_gain * g * m + b;
			w[t][p] = V > 0 ? g * drive[l] / sqrt(V) : 0;
		}
	}
	/* C_pq = Σ_l Σ_l' w_lp w_l'q G[l][l'][p][q]; the (l', l) block is the transpose of
	 * (l, l'), so each unordered pair is read once */
	for (int t = 0; t < n; t++) {
		const double *wl = w[t];
		const double *B = pp->gram + ((size_t)on[t] * L + on[t]) * P * P;

		for (int p = 0; p < P; p++)
			for (int q = 0; q < P; q++)
				C[p * P + q] += wl[p] * wl[q] * B[p * P + q];
		for (int u = t + 1; u < n; u++) {
			const double *wm = w[u];

			B = pp->gram + ((size_t)on[t] * L + on[u]) * P * P;
			for (int p = 0; p < P; p++)
				for (int q = 0; q < P; q++)
					C[p * P + q] += wl[p] * wm[q] * B[p * P + q] +
							wm[p] * wl[q] * B[q * P + p];
		}
	}
}

static int leds_on(int L, const double *drive, int *on)
{
	int n = 0;

	for (int l = 0; l < L; l++)
		if (drive[l] > 0)
			on[n++] = l;
	return n;
}

void plan_fisher_pattern(const struct plan_problem *pb, int pearl, const double *drive,
			 double exposure_us, double *F)
{
	int on[PLAN_MAX_LEDS], n = leds_on(pb->led_count, drive, on);
	double C[P * P];

	pattern_info(pb, &pb->pearls[pearl], on, n, drive, exposure_us, C);
	for (int i = 0; i < P * P; i++)
		F[i] += C[i];
}

void plan_fisher_exact_images(const struct plan_sensor *s, int L, size_t N, double weight,
			      const float *basis, const float *deriv, const double *drive,
			      double exposure_us, double *F)
{
	int on[PLAN_MAX_LEDS], n = 0;
	double g = s->frame_per_radiance_us * exposure_us;
	double b = s->read_var + s->dark_var_per_us * exposure_us;
	double clip = s->clip_level > 0 ? s->clip_level : INFINITY, A[P * P] = { 0 };

	for (int l = 0; l < L; l++)
		if (drive[l] > 0)
			on[n++] = l;
	/* F += Σ_i w J_i J_iᵀ / (a v_i + b),  v_i = g Σ d_l B_li,  J_ip = g Σ d_l D_lip,
	 * over the entries the sensor does not clip (v_i < clip); the upper triangle summed
	 * apart, one division an entry */
	for (size_t i = 0; i < N; i++) {
		double v = 0, J[P] = { 0 }, var, c;

		for (int t = 0; t < n; t++) {
			int l = on[t];

			v += drive[l] * basis[(size_t)l * N + i];
			for (int p = 0; p < P; p++)
				J[p] += drive[l] * deriv[((size_t)l * P + p) * N + i];
		}
		var = s->noise_gain * g * v + b;
		if (!(var > 0) || g * v >= clip)
			continue;
		c = weight * g * g / var;
		for (int p = 0; p < P; p++) {
			double cp = c * J[p];

			for (int q = p; q < P; q++)
				A[p * P + q] += cp * J[q];
		}
	}
	for (int p = 0; p < P; p++)
		for (int q = p; q < P; q++) {
			F[p * P + q] += A[p * P + q];
			if (q != p)
				F[q * P + p] += A[p * P + q];
		}
}

void plan_fisher_pattern_exact(const struct plan_problem *pb, int pearl, const double *drive,
			       double exposure_us, double *F)
{
	const struct plan_pearl *pp = &pb->pearls[pearl];

	if (!pp->basis || !pp->deriv)
		return;
	plan_fisher_exact_images(&pb->sensor, pb->led_count, (size_t)pp->entry_count, pp->weight,
				 pp->basis, pp->deriv, drive, exposure_us, F);
}

/* ---- the bound ---------------------------------------------------------------------------- */

/* In-place Cholesky of an n × n SPD matrix (lower triangle): 0 or -EDOM. */
static int cholesky(double *A, int n)
{
	for (int j = 0; j < n; j++) {
		double d = A[j * n + j];

		for (int k = 0; k < j; k++)
			d -= A[j * n + k] * A[j * n + k];
		if (!(d > 0))
			return -EDOM;
		d = sqrt(d);
		A[j * n + j] = d;
		for (int i = j + 1; i < n; i++) {
			double v = A[i * n + j];

			for (int k = 0; k < j; k++)
				v -= A[i * n + k] * A[j * n + k];
			A[i * n + j] = v / d;
		}
	}
	return 0;
}

/* Solve L Lᵀ x = b in place. */
static void cholesky_solve(const double *Lm, int n, double *x)
{
	for (int i = 0; i < n; i++) {
		double v = x[i];

		for (int k = 0; k < i; k++)
			v -= Lm[i * n + k] * x[k];
		x[i] = v / Lm[i * n + i];
	}
	for (int i = n - 1; i >= 0; i--) {
		double v = x[i];

		for (int k = i + 1; k < n; k++)
			v -= Lm[k * n + i] * x[k];
		x[i] = v / Lm[i * n + i];
	}
}

int plan_crb_general(const double *F, int n, int g, double *cov)
{
	double S[PLAN_PARAM_COUNT * PLAN_PARAM_COUNT], Fnn[PLAN_PARAM_COUNT * PLAN_PARAM_COUNT];
	int m = n - g;

	if (g < 1 || n > PLAN_PARAM_COUNT || m < 0)
		return -EDOM;
	/* Schur complement S = F_gg − F_gn F_nn⁻¹ F_ng: the information left about the graded
	 * parameters once the nuisance ones are estimated too; CRB_gg = S⁻¹ */
	for (int i = 0; i < g; i++)
		for (int j = 0; j < g; j++)
			S[i * g + j] = F[i * n + j];
	if (m > 0) {
		for (int i = 0; i < m; i++)
			for (int j = 0; j < m; j++)
				Fnn[i * m + j] = F[(g + i) * n + g + j];
		if (cholesky(Fnn, m))
			return -EDOM;
		for (int j = 0; j < g; j++) {
			double x[PLAN_PARAM_COUNT];

			for (int i = 0; i < m; i++)
				x[i] = F[(g + i) * n + j];
			cholesky_solve(Fnn, m, x);
			for (int i = 0; i < g; i++) {
				double v = 0;

				for (int k = 0; k < m; k++)
					v += F[i * n + g + k] * x[k];
				S[i * g + j] -= v;
			}
		}
	}
	if (cholesky(S, g))
		return -EDOM;
	for (int j = 0; j < g; j++) {
		double x[PLAN_PARAM_COUNT] = { 0 };

		x[j] = 1;
		cholesky_solve(S, g, x);
		for (int i = 0; i < g; i++)
			cov[i * g + j] = x[i];
	}
	return 0;
}

/* ---- evaluation --------------------------------------------------------------------------- */

enum { CRB_G = PLAN_GRADED, CRB_M = P - PLAN_GRADED };

static int max_threads(void)
{
#ifdef _OPENMP
	return omp_get_max_threads();
#else
	return 1;
#endif
}

static int thread_num(void)
{
#ifdef _OPENMP
	return omp_get_thread_num();
#else
	return 0;
#endif
}

/* plan_evaluate's threads: at least this much work (units below, ≈ 0.1 ms; a sparse plan of
 * four patterns for 50 pearls is ≈ 1,200) */
#define PARALLEL_WORK 512

/* plan_crb_general's steps at the fixed sizes (P parameters, PLAN_GRADED graded), the loop
 * bounds known to the compiler: the same operations in the same order, so the same result. */
static int crb_fixed(const double *A, double *cov)
{
	double S[CRB_G * CRB_G], Ln[CRB_M * CRB_M];

	for (int i = 0; i < CRB_G; i++)
		for (int j = 0; j < CRB_G; j++)
			S[i * CRB_G + j] = A[i * P + j];
	for (int i = 0; i < CRB_M; i++)
		for (int j = 0; j < CRB_M; j++)
			Ln[i * CRB_M + j] = A[(CRB_G + i) * P + CRB_G + j];
	for (int j = 0; j < CRB_M; j++) {
		double d = Ln[j * CRB_M + j];

		for (int k = 0; k < j; k++)
			d -= Ln[j * CRB_M + k] * Ln[j * CRB_M + k];
		if (!(d > 0))
			return -EDOM;
		d = sqrt(d);
		Ln[j * CRB_M + j] = d;
		for (int i = j + 1; i < CRB_M; i++) {
			double v = Ln[i * CRB_M + j];

			for (int k = 0; k < j; k++)
				v -= Ln[i * CRB_M + k] * Ln[j * CRB_M + k];
			Ln[i * CRB_M + j] = v / d;
		}
	}
	for (int j = 0; j < CRB_G; j++) {
		double x[CRB_M];

		for (int i = 0; i < CRB_M; i++)
			x[i] = A[(CRB_G + i) * P + j];
		for (int i = 0; i < CRB_M; i++) {
			double v = x[i];

			for (int k = 0; k < i; k++)
				v -= Ln[i * CRB_M + k] * x[k];
			x[i] = v / Ln[i * CRB_M + i];
		}
		for (int i = CRB_M - 1; i >= 0; i--) {
			double v = x[i];

			for (int k = i + 1; k < CRB_M; k++)
				v -= Ln[k * CRB_M + i] * x[k];
			x[i] = v / Ln[i * CRB_M + i];
		}
		for (int i = 0; i < CRB_G; i++) {
			double v = 0;

			for (int k = 0; k < CRB_M; k++)
				v += A[i * P + CRB_G + k] * x[k];
			S[i * CRB_G + j] -= v;
		}
	}
	/* the graded block: its own Cholesky factor and inverse, as plan_crb_general */
	if (cholesky(S, CRB_G))
		return -EDOM;
	for (int j = 0; j < CRB_G; j++) {
		double x[CRB_G] = { 0 };

		x[j] = 1;
		cholesky_solve(S, CRB_G, x);
		for (int i = 0; i < CRB_G; i++)
			cov[i * CRB_G + j] = x[i];
	}
	return 0;
}

int plan_crb(const struct plan_problem *pb, const double *F, double *cov)
{
	double A[P * P];

	memcpy(A, F, sizeof(A));
	for (int p = 0; p < P; p++)
		if (pb->prior_sigma[p] > 0)
			A[p * P + p] += 1.0 / (pb->prior_sigma[p] * pb->prior_sigma[p]);
	return crb_fixed(A, cov);
}

/* σ_g of one pearl's information F (INFINITY where the bound does not exist) */
static void pearl_sigma(const struct plan_problem *pb, const double *F, double *sig)
{
	double cov[PLAN_GRADED * PLAN_GRADED];

	if (plan_crb(pb, F, cov)) {
		for (int g = 0; g < PLAN_GRADED; g++)
			sig[g] = INFINITY;
	} else {
		for (int g = 0; g < PLAN_GRADED; g++)
			sig[g] = sqrt(cov[g * PLAN_GRADED + g]);
	}
}

/* the merit: e zeroed, then eval_add of each pearl's σ in pearl order, then eval_finish */
static void eval_add(const struct plan_problem *pb, struct plan_eval *e, const double *sig)
{
	for (int g = 0; g < PLAN_GRADED; g++) {
		e->objective += sig[g] / pb->graded_scale[g];
		e->sigma_mean[g] += sig[g];
		e->sigma_rms[g] += sig[g] * sig[g];
	}
}

static void eval_finish(struct plan_eval *e, size_t np)
{
	e->objective /= (double)np;
	for (int g = 0; g < PLAN_GRADED; g++) {
		e->sigma_mean[g] /= (double)np;
		e->sigma_rms[g] = sqrt(e->sigma_rms[g] / (double)np);
	}
}

static int plan_check(const struct plan_problem *pb, const struct plan *pl)
{
	if (pl->pattern_count < 0 || pl->pattern_count > PLAN_MAX_PATTERNS)
		return -EINVAL;
	for (int k = 0; k < pl->pattern_count; k++) {
		if (!(pl->exposure_us[k] > 0) || !isfinite(pl->exposure_us[k]))
			return -EINVAL;
		for (int l = 0; l < pb->led_count; l++)
			if (!(pl->drive[k][l] >= 0 && pl->drive[k][l] <= 1))
				return -EINVAL;
	}
	return 0;
}

/* A batch's distinct patterns (the same drives and exposure, bit for bit): the search's
 * candidates share all but one pattern with the plan they move from, so each distinct
 * pattern is computed once per pearl and the plans sum their patterns from those. */
struct batch {
	int nu;                 /* distinct patterns */
	int *idx;               /* [Σ pattern_count]: each plan's patterns, in order */
	int *first;             /* [count + 1]: plan c's patterns are idx[first[c] ..] */
	const double **drive;   /* [nu] */
	double *exposure;       /* [nu] */
	int *on_first;          /* [nu + 1]: pattern u's LEDs are on[on_first[u] ..] */
	int *on;
	void *mem;
};

static uint64_t pattern_hash(const double *drive, int L, double exposure)
{
	uint64_t h = 0xcbf29ce484222325ull, x;

	for (int l = 0; l <= L; l++) {
		memcpy(&x, l < L ? &drive[l] : &exposure, sizeof(x));
		h = (h ^ x) * 0x100000001b3ull;
		h ^= h >> 29;
	}
	return h;
}

static int batch_make(const struct plan_problem *pb, const struct plan *plans, int count,
		      struct batch *bt)
{
	int L = pb->led_count, total = 0, tsize = 16, non = 0;
	int *table;
	size_t bytes;
	unsigned char *m;

	for (int c = 0; c < count; c++)
		total += plans[c].pattern_count;
	while (tsize < 2 * total)
		tsize *= 2;
	bytes = (size_t)total * sizeof(int) + (size_t)(count + 1) * sizeof(int) +
		(size_t)total * (sizeof(double *) + sizeof(double)) +
		(size_t)(total + 1) * sizeof(int) + (size_t)total * L * sizeof(int) +
		(size_t)tsize * sizeof(int) + 64;
	bt->mem = m = malloc(bytes);
	if (!m)
		return -ENOMEM;
	/* pointers first (alignment), then doubles, then ints */
	bt->drive = (const double **)(void *)m;
	m += (size_t)total * sizeof(double *);
	bt->exposure = (double *)(void *)m;
	m += (size_t)total * sizeof(double);
	bt->idx = (int *)(void *)m;
	bt->first = bt->idx + total;
	bt->on_first = bt->first + count + 1;
	bt->on = bt->on_first + total + 1;
	table = bt->on + (size_t)total * L;
	for (int i = 0; i < tsize; i++)
		table[i] = -1;
	bt->nu = 0;
	total = 0;
	for (int c = 0; c < count; c++) {
		bt->first[c] = total;
		for (int k = 0; k < plans[c].pattern_count; k++) {
			const double *d = plans[c].drive[k];
			double ex = plans[c].exposure_us[k];
			uint64_t h = pattern_hash(d, L, ex);
			int slot = (int)(h & (uint64_t)(tsize - 1)), u;

			for (;;) {
				u = table[slot];
				if (u < 0 || (!memcmp(&bt->exposure[u], &ex, sizeof(ex)) &&
					      !memcmp(bt->drive[u], d, (size_t)L * sizeof(double))))
					break;
				slot = (slot + 1) & (tsize - 1);
			}
			if (u < 0) {
				u = table[slot] = bt->nu++;
				bt->drive[u] = d;
				bt->exposure[u] = ex;
				bt->on_first[u] = non;
				for (int l = 0; l < L; l++)
					if (d[l] > 0)
						bt->on[non++] = l;
			}
			bt->idx[total++] = u;
		}
	}
	bt->first[count] = total;
	bt->on_first[bt->nu] = non;
	return 0;
}

int plan_evaluate(const struct plan_problem *pb, const struct plan *plans, int count,
		  struct plan_eval *out, double *per_pearl_sigma)
{
	size_t np = (size_t)pb->pearl_count;
	struct batch bt;
	double *sig = NULL, *scratch = NULL;
	int ret = 0, threads;
	long work = 0;

	if (count < 0 || pb->led_count < 1 || pb->led_count > PLAN_MAX_LEDS ||
	    pb->pearl_count < 1 || pb->rank_count < 1)
		return -EINVAL;
	for (int c = 0; c < count; c++)
		if (plan_check(pb, &plans[c]))
			return -EINVAL;
	if (!count)
		return 0;
	if (batch_make(pb, plans, count, &bt))
		return -ENOMEM;
	/* the work in units of about one LED's own term (≈ 0.2 µs): per pattern and pearl the
	 * bound, each LED and each pair */
	for (int u = 0; u < bt.nu; u++) {
		long n = bt.on_first[u + 1] - bt.on_first[u];

		work += 2 + n + n * (n - 1) / 2;
	}
	work *= (pb->pearl_count + pb->rank_count - 1 - pb->rank) / pb->rank_count;
	if (pb->exact)
		work = PARALLEL_WORK; /* per pixel: always enough */
	threads = work >= PARALLEL_WORK ? max_threads() : 1;
	/* each thread's distinct patterns for the pearl at hand, allocated before the region
	 * (one barrier a call, at its end) */
	scratch = malloc((size_t)threads * bt.nu * P * P * sizeof(double));
	if (!scratch) {
		ret = -ENOMEM;
		goto out;
	}
	sig = calloc((size_t)count * np * PLAN_GRADED, sizeof(double));
	if (!sig) {
		ret = -ENOMEM;
		goto out;
	}
	/* per pearl (one thread each, all of this rank's pearls): every distinct pattern's
	 * information, then each plan's sum in pattern order and its bound. Each σ is made by
	 * one thread the same way whatever the thread count, and (one contributor per slot in
	 * the reduce) whatever the ranks. A pearl's blocks stay in cache over the batch.
	 * Threads only for enough work: a region ends when its last thread does, so on a busy
	 * machine a thread that is not running costs up to a time slice (milliseconds), more
	 * than a sparse plan's evaluation (≈ 0.2 ms for 50 pearls); on idle cores one plan
	 * still gains from two threads, and that is the case this serves. */
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads) if (threads > 1)
	for (int i = 0; i < pb->pearl_count; i++) {
		double *C = scratch + (size_t)thread_num() * bt.nu * P * P;

		if (i % pb->rank_count != pb->rank)
			continue;
		for (int u = 0; u < bt.nu; u++) {
			double *Cu = C + (size_t)u * P * P;
			const int *on = bt.on + bt.on_first[u];
			int n = bt.on_first[u + 1] - bt.on_first[u];

			if (pb->exact) {
				memset(Cu, 0, P * P * sizeof(double));
				plan_fisher_pattern_exact(pb, i, bt.drive[u], bt.exposure[u], Cu);
			} else {
				pattern_info(pb, &pb->pearls[i], on, n, bt.drive[u], bt.exposure[u],
					     Cu);
			}
		}
		for (int c = 0; c < count; c++) {
			double F[P * P] = { 0 };

			for (int j = bt.first[c]; j < bt.first[c + 1]; j++) {
				const double *Cu = C + (size_t)bt.idx[j] * P * P;

#pragma omp simd
				for (int e = 0; e < P * P; e++)
					F[e] += Cu[e];
			}
			pearl_sigma(pb, F, sig + ((size_t)c * np + (size_t)i) * PLAN_GRADED);
		}
	}
	if (pb->reduce && pb->rank_count > 1)
		pb->reduce(sig, (size_t)count * np * PLAN_GRADED, pb->reduce_user);

	for (int c = 0; c < count; c++) {
		struct plan_eval *e = &out[c];
		const struct plan *pl = &plans[c];
		const double *sc = sig + (size_t)c * np * PLAN_GRADED;

		memset(e, 0, sizeof(*e));
		for (size_t i = 0; i < np; i++)
			eval_add(pb, e, sc + i * PLAN_GRADED);
		eval_finish(e, np);
		if (per_pearl_sigma)
			memcpy(per_pearl_sigma + (size_t)c * np * PLAN_GRADED, sc,
			       np * PLAN_GRADED * sizeof(double));
		for (int k = 0; k < pl->pattern_count; k++)
			e->capture_us += pl->exposure_us[k] + pb->settle_us;
		e->direction_share = plan_direction_share(pb->irradiance, pb->led_count, pl);
		if (!pl->pattern_count)
			e->objective = INFINITY;
	}
out:
	free(scratch);
	free(sig);
	free(bt.mem);
	return ret;
}

double plan_peak_level(const struct plan_problem *pb, const struct plan *pl)
{
	double peak = 0;

	for (int k = 0; k < pl->pattern_count; k++) {
		double level = pb->sensor.frame_per_radiance_us * pl->exposure_us[k] *
			       brightest_radiance(pb, pl->drive[k]);

		if (level > peak)
			peak = level;
	}
	return peak;
}

void plan_evaluate_fisher(const struct plan_problem *pb, const double *F, struct plan_eval *e,
			  double *per_pearl_sigma)
{
	size_t np = (size_t)pb->pearl_count;

	memset(e, 0, sizeof(*e));
	for (size_t i = 0; i < np; i++) {
		double sig[PLAN_GRADED];

		pearl_sigma(pb, F + i * P * P, sig);
		eval_add(pb, e, sig);
		if (per_pearl_sigma)
			memcpy(per_pearl_sigma + i * PLAN_GRADED, sig, sizeof(sig));
	}
	eval_finish(e, np);
}
