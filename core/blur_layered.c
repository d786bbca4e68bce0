/* The layered Beckmann blur and its fit to the Monte Carlo table. See blur_layered.h. */
#include "blur_layered.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <nlopt.h>

void blur_layered_from_render(const struct render_blur *blur, double m,
			      struct blur_layered_params *p)
{
	p->layers = blur->layers;
	p->growth = blur->growth;
	p->decay = blur->decay;
	p->strength = blur->strength;
	p->m = m;
}

int blur_layered_validate(const struct blur_layered_params *p)
{
	if (p->layers < 1 || p->layers > BLUR_LAYERED_MAX_LAYERS)
		return -EINVAL;
	if (!(isfinite(p->growth) && p->growth >= 0) || !(isfinite(p->decay) && p->decay > 0) ||
	    !(isfinite(p->strength) && p->strength >= 0) || !(isfinite(p->m) && p->m > 0))
		return -EINVAL;
	return 0;
}

/* Smith G1 for Beckmann, Walter, Marschner, Li, Torrance, EGSR 2007, eq. 27:
 * a = 1/(m tan θ); G1 = (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²) for a < 1.6, else 1. */
static double g1_tan(double tan_theta, double m)
{
	double a;

	if (!(tan_theta > 0))
		return 1;
	a = 1 / (m * tan_theta);
	if (a >= 1.6)
		return 1;
	return (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a);
}

/* Lobe weights w_i = strength decay^i / Σ decay^j and widths m_i = m (1 + growth i). */
static void lobes(const struct blur_layered_params *p, double *w, double *mi)
{
	double sum = 0;

	for (int i = 0; i < p->layers; i++) {
		w[i] = pow(p->decay, i + 1);
		sum += w[i];
		mi[i] = p->m * (1 + p->growth * (i + 1));
	}
	for (int i = 0; i < p->layers; i++)
		w[i] *= p->strength / sum;
}

/* Geometry of one (l, v) pair that the parameters do not change. */
struct pair_geom {
	double tan2_delta, inv_c4; /* of h; 1/cos⁴δ */
	double tan_l, tan_v;
	double inv_4clcv;
};

static int pair_geom(const double l[3], const double v[3], struct pair_geom *g)
{
	double h[3] = { l[0] + v[0], l[1] + v[1], l[2] + v[2] }, hn, c2;

	if (!(l[2] > 0 && v[2] > 0))
		return -1;
	hn = h[0] * h[0] + h[1] * h[1] + h[2] * h[2];
	c2 = h[2] * h[2] / hn;
	g->tan2_delta = (1 - c2) / c2;
	g->inv_c4 = 1 / (c2 * c2);
	g->tan_l = sqrt(fmax(0, 1 - l[2] * l[2])) / l[2];
	g->tan_v = sqrt(fmax(0, 1 - v[2] * v[2])) / v[2];
	g->inv_4clcv = 1 / (4 * l[2] * v[2]);
	return 0;
}

/* Σ w_i ρ^{i/N} D_{m_i}(h) G1(l) G1(v) / (4 cos θ_l cos θ_v), D = exp(−tan²δ/m²)/(π m² cos⁴δ). */
static double eval_geom(const struct blur_layered_params *p, const double *w, const double *mi,
			const struct pair_geom *g, double rho)
{
	double sum = 0, G;

	for (int i = 0; i < p->layers; i++) {
		double m2 = mi[i] * mi[i], tint = rho == 1 ? 1 : pow(rho, (double)(i + 1) / p->layers);

		sum += w[i] * tint * exp(-g->tan2_delta / m2) / (M_PI * m2);
	}
	G = g1_tan(g->tan_l, mi[p->layers - 1]) * g1_tan(g->tan_v, mi[p->layers - 1]);
	return sum * g->inv_c4 * G * g->inv_4clcv;
}

double blur_layered_brdf(const struct blur_layered_params *p, const double l[3],
			 const double v[3], double rho)
{
	double w[BLUR_LAYERED_MAX_LAYERS], mi[BLUR_LAYERED_MAX_LAYERS];
	struct pair_geom g;

	if (blur_layered_validate(p) || pair_geom(l, v, &g))
		return 0;
	lobes(p, w, mi);
	return eval_geom(p, w, mi, &g, rho);
}

/* Sample s of a bin: equal projected solid angle sub-cells (uniform in sin²θ and in φ). The
 * light is at azimuth 180° from the mirror direction: l = (−sin θ_in, 0, cos θ_in). */
static void bin_sample(const struct subsurface_mc_params *lay, int a, int j, int k, int sub,
		       int s, double l[3], double v[3])
{
	double ti = lay->theta_in_deg[a] * M_PI / 180;
	double lo = j * 0.5 * M_PI / lay->theta_out_bins, hi = (j + 1) * 0.5 * M_PI / lay->theta_out_bins;
	double s2lo = sin(lo) * sin(lo), s2hi = sin(hi) * sin(hi);
	double s2 = s2lo + (s / sub + 0.5) / sub * (s2hi - s2lo);
	double ph = (k + (s % sub + 0.5) / sub) * M_PI / lay->phi_out_bins;
	double st = sqrt(s2), ct = sqrt(1 - s2);

	l[0] = -sin(ti);
	l[1] = 0;
	l[2] = cos(ti);
	v[0] = st * cos(ph);
	v[1] = st * sin(ph);
	v[2] = ct;
}

static double bin_proj(const struct subsurface_mc_params *lay, int j)
{
	double lo = j * 0.5 * M_PI / lay->theta_out_bins, hi = (j + 1) * 0.5 * M_PI / lay->theta_out_bins;

	return M_PI / lay->phi_out_bins * (sin(hi) * sin(hi) - sin(lo) * sin(lo));
}

int blur_layered_fill_table(const struct blur_layered_params *p,
			    const struct subsurface_mc_params *lay, int sub, double *out)
{
	double w[BLUR_LAYERED_MAX_LAYERS], mi[BLUR_LAYERED_MAX_LAYERS];

	if (blur_layered_validate(p) || subsurface_mc_params_validate(lay) || sub < 1)
		return -EINVAL;
	lobes(p, w, mi);
	for (int a = 0; a < lay->theta_in_count; a++)
		for (int j = 0; j < lay->theta_out_bins; j++)
			for (int k = 0; k < lay->phi_out_bins; k++) {
				double sum = 0;

				for (int s = 0; s < sub * sub; s++) {
					double l[3], v[3];
					struct pair_geom g;

					bin_sample(lay, a, j, k, sub, s, l, v);
					if (!pair_geom(l, v, &g))
						sum += eval_geom(p, w, mi, &g, 1);
				}
				out[subsurface_mc_cell(lay, a, j, k)] = sum / (sub * sub);
			}
	return 0;
}

/* Precomputed geometry of every fitted bin. */
struct fit_data {
	const struct subsurface_mc_table *table;
	int sub, row0, row1, fit_m, layers;
	double m_fixed;
	struct pair_geom *geom;  /* [bin][s], bins of rows row0..row1−1 in table order */
	char *valid;
	double *proj;            /* [j] */
	int evaluations;
};

static void x_to_params(const struct fit_data *fd, const double *x, struct blur_layered_params *p)
{
	p->layers = fd->layers;
	p->growth = x[0];
	p->decay = x[1];
	p->strength = x[2];
	p->m = fd->fit_m ? x[3] : fd->m_fixed;
}

/* Σ (f − f_mc)² proj per row (num) and Σ f_mc² proj (den). */
static void fit_sums(const struct fit_data *fd, const struct blur_layered_params *p,
		     double *num, double *den)
{
	const struct subsurface_mc_params *lay = &fd->table->params;
	const int ss = fd->sub * fd->sub, nj = lay->theta_out_bins, nk = lay->phi_out_bins;
	double w[BLUR_LAYERED_MAX_LAYERS], mi[BLUR_LAYERED_MAX_LAYERS];
	size_t b = 0;

	lobes(p, w, mi);
	for (int a = fd->row0; a < fd->row1; a++) {
		num[a] = den[a] = 0;
		for (int j = 0; j < nj; j++)
			for (int k = 0; k < nk; k++, b++) {
				double f = 0, fmc = fd->table->brdf[subsurface_mc_cell(lay, a, j, k)];

				for (int s = 0; s < ss; s++)
					if (fd->valid[b * ss + s])
						f += eval_geom(p, w, mi, &fd->geom[b * ss + s], 1);
				f /= ss;
				num[a] += (f - fmc) * (f - fmc) * fd->proj[j];
				den[a] += fmc * fmc * fd->proj[j];
			}
	}
}

static double fit_objective(unsigned n, const double *x, double *grad, void *data)
{
	struct fit_data *fd = data;
	struct blur_layered_params p;
	double num[SUBSURFACE_MC_MAX_THETA_IN], den[SUBSURFACE_MC_MAX_THETA_IN], sum = 0;

	(void)n;
	(void)grad;
	fd->evaluations++;
	x_to_params(fd, x, &p);
	fit_sums(fd, &p, num, den);
	for (int a = fd->row0; a < fd->row1; a++)
		sum += num[a];
	return sum;
}

static int fit_data_init(struct fit_data *fd, const struct subsurface_mc_table *t, int sub,
			 int row)
{
	const struct subsurface_mc_params *lay = &t->params;
	const int ss = sub * sub;
	size_t nb, b = 0;

	memset(fd, 0, sizeof(*fd));
	if (!t->brdf || subsurface_mc_params_validate(lay) || sub < 1 || sub > 16 ||
	    row < -1 || row >= lay->theta_in_count)
		return -EINVAL;
	fd->table = t;
	fd->sub = sub;
	fd->row0 = row < 0 ? 0 : row;
	fd->row1 = row < 0 ? lay->theta_in_count : row + 1;
	nb = (size_t)(fd->row1 - fd->row0) * lay->theta_out_bins * lay->phi_out_bins;
	fd->geom = malloc(sizeof(*fd->geom) * nb * ss);
	fd->valid = malloc(nb * ss);
	fd->proj = malloc(sizeof(double) * lay->theta_out_bins);
	if (!fd->geom || !fd->valid || !fd->proj) {
		free(fd->geom);
		free(fd->valid);
		free(fd->proj);
		return -ENOMEM;
	}
	for (int j = 0; j < lay->theta_out_bins; j++)
		fd->proj[j] = bin_proj(lay, j);
	for (int a = fd->row0; a < fd->row1; a++)
		for (int j = 0; j < lay->theta_out_bins; j++)
			for (int k = 0; k < lay->phi_out_bins; k++, b++)
				for (int s = 0; s < ss; s++) {
					double l[3], v[3];

					bin_sample(lay, a, j, k, sub, s, l, v);
					fd->valid[b * ss + s] = !pair_geom(l, v, &fd->geom[b * ss + s]);
				}
	return 0;
}

static void fit_data_free(struct fit_data *fd)
{
	free(fd->geom);
	free(fd->valid);
	free(fd->proj);
}

static void fill_residuals(const struct fit_data *fd, const struct blur_layered_params *p,
			   struct blur_layered_fit_result *r)
{
	double num[SUBSURFACE_MC_MAX_THETA_IN], den[SUBSURFACE_MC_MAX_THETA_IN], sn = 0, sd = 0;

	fit_sums(fd, p, num, den);
	for (int a = 0; a < SUBSURFACE_MC_MAX_THETA_IN; a++)
		r->residual[a] = NAN;
	for (int a = fd->row0; a < fd->row1; a++) {
		r->residual[a] = den[a] > 0 ? sqrt(num[a] / den[a]) : NAN;
		sn += num[a];
		sd += den[a];
	}
	r->residual_all = sd > 0 ? sqrt(sn / sd) : NAN;
	r->params = *p;
}

void blur_layered_fit_options_default(struct blur_layered_fit_options *o)
{
	o->fit_m = 0;
	o->theta_in_row = -1;
	o->sub = 2;
	o->max_evaluations = 600;
}

int blur_layered_residual(const struct blur_layered_params *p,
			  const struct subsurface_mc_table *table, int sub,
			  struct blur_layered_fit_result *r)
{
	struct fit_data fd;
	int ret;

	if (blur_layered_validate(p))
		return -EINVAL;
	ret = fit_data_init(&fd, table, sub, -1);
	if (ret)
		return ret;
	memset(r, 0, sizeof(*r));
	fill_residuals(&fd, p, r);
	fit_data_free(&fd);
	return 0;
}

int blur_layered_fit(const struct subsurface_mc_table *table,
		     const struct blur_layered_params *start,
		     const struct blur_layered_fit_options *opt, struct blur_layered_fit_result *r)
{
	const double lb[4] = { 0, 0.02, 0, 0.005 }, ub[4] = { 20, 5, 5, 2 };
	struct fit_data fd;
	struct blur_layered_params p;
	double x[4], minf;
	unsigned n;
	nlopt_opt o;
	int ret;

	if (blur_layered_validate(start) || opt->max_evaluations < 1)
		return -EINVAL;
	ret = fit_data_init(&fd, table, opt->sub, opt->theta_in_row);
	if (ret)
		return ret;
	fd.fit_m = opt->fit_m;
	fd.layers = start->layers;
	fd.m_fixed = start->m;
	n = opt->fit_m ? 4 : 3;
	x[0] = start->growth;
	x[1] = start->decay;
	x[2] = start->strength;
	x[3] = start->m;
	for (unsigned i = 0; i < n; i++)
		x[i] = fmin(fmax(x[i], lb[i]), ub[i]);
	o = nlopt_create(NLOPT_LN_BOBYQA, n);
	if (!o) {
		fit_data_free(&fd);
		return -ENOMEM;
	}
	nlopt_set_lower_bounds(o, lb);
	nlopt_set_upper_bounds(o, ub);
	nlopt_set_min_objective(o, fit_objective, &fd);
	nlopt_set_xtol_rel(o, 1e-7);
	nlopt_set_ftol_rel(o, 1e-12);
	nlopt_set_maxeval(o, opt->max_evaluations);
	memset(r, 0, sizeof(*r));
	r->nlopt_status = nlopt_optimize(o, x, &minf);
	nlopt_destroy(o);
	if (r->nlopt_status < 0 && r->nlopt_status != NLOPT_ROUNDOFF_LIMITED) {
		fit_data_free(&fd);
		return -EIO;
	}
	x_to_params(&fd, x, &p);
	fill_residuals(&fd, &p, r);
	r->evaluations = fd.evaluations;
	fit_data_free(&fd);
	return 0;
}
