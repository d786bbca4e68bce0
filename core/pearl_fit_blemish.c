/* Blemishes: spots found as local maxima of a matched-profile fit to the residual, counted in
 * the zone about the view's centre, their pixels kept out of the grain's tilt and the final
 * chi-square. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The blemish zone (the part of the surface the estimator searches and the truth is counted
 * on): surface points whose outward normal is within zone_deg of the direction to the camera.
 * A spot is counted where its centre lies.
 *
 * A spot of coverage β dims every surface component by (1 − β) and adds β × grey albedo ×
 * irradiance/π (render.h), so with the model m of a value and D its white Lambert term the
 * residual is β t, t = BLEMISH_GREY F α D − (pearl part of m): one β for every frame and
 * channel. The grain leaves a residual far above the noise that no spot search may count:
 * its sheen (a grey albedo field with features of 0.4 mm, about five pixels), the error of
 * the per-pixel tilt estimate (largest where the shading is steep) and the highlight's
 * misfit (glints, a roughness or shape the model has not quite). So each candidate centre is
 * a weighted least squares over the (2 BLEMISH_WIN + 1)² pixels about it,
 *
 *   r_o(x) = β T(x) t_o(x) + c_o + c_o' dx + c_o'' dy + e,
 *
 * every value o (frame and channel) with a plane of its own (any smooth residual, whatever
 * its colour or frame, is not a spot), and T the spot's coverage as the renderer draws it (1
 * within 0.7 of the radius, a smoothstep to 0 at it, in the chord on the pearl's sphere),
 * averaged over each pixel's four full-resolution sub-pixels, from the pixels' surface
 * points: foreshortening and the sub-pixel position included, so a spot's β̂ is about 1. A
 * value's variance is the noise model's, plus the grain texture's (the diagonal of
 * fit_chi2_texture's D Dᵀ: what the tilt the estimate leaves unknown does to it), plus
 * (BLEMISH_SPEC_REL × its highlight and blur)²: the highlight's own model error, most of the
 * variance where the highlight dominates. Those values stay in: a spot dims the highlight too (1 − β), so they
 * see it; left out where above half the model, a spot facing the camera under a broad
 * highlight or on a dark body went unseen and the usable zone had a hole there
 * (test_blemish_under_highlight). A spot: the largest z = β̂ / σ(β̂) within
 * BLEMISH_SEP pixels (one count per spot; pixels outside the zone compete too, so a spot
 * centred just outside is not counted in the zone beside it), at a centre in the usable
 * zone, refined over a third of a pixel, with z
 * above BLEMISH_Z κ, β̂ within [BLEMISH_BETA_MIN, BLEMISH_BETA_MAX] (β is a coverage: grain
 * that happens to match the profile does so at any scale) and the spot's term explaining at
 * least BLEMISH_EXPLAINED of what is left under its profile once the planes are out (a spot
 * dims every frame alike; a glint does not). κ ≥ 1 scales the threshold to the residual's
 * real spread, what the variance model misses: 1.4826 × the median |z| over the zone's
 * centres (spots are few). The usable zone: centres with coverage 1 and at least half
 * their values, where a spot would clear the threshold (BLEMISH_Z κ σ(β̂) ≤ BLEMISH_SEEN);
 * its area is Σ pixel footprint / (n·v). Spots are counted on that area only, so the parts
 * of the zone where none could be seen (the highlight, a body whose albedo is the spot's
 * grey) do not bias the density. Dark spots on a light pearl and light spots on a dark one
 * alike. Measured (bench/bench_grade.c): a spot near the zone's rim (n·v ≈ 0.6) comes out
 * at β̂ ≈ 0.2–0.4 and is missed. */
#define BLEMISH_GREY 0.35      /* render_scene_default's blemish_albedo, the sim's */
#define BLEMISH_RADIUS_MM 0.15 /* and its blemish_radius_mm (model_pearl's) */
#define BLEMISH_WIN 3
#define BLEMISH_Z 5.0
#define BLEMISH_BETA_MIN 0.5
#define BLEMISH_BETA_MAX 1.6
#define BLEMISH_SEEN 0.5
#define BLEMISH_EXPLAINED 0.5
#define BLEMISH_SPEC_REL 0.2
#define BLEMISH_SEP 3

/* The pixels: each one's surface point (from the pearl's centre, mm) and whether it has data;
 * per pixel and value t, r and the weight 1 / variance (0: no value). */
struct blemish_data {
	float *p;
	unsigned char *ok;
	float *tv, *rv, *wv;
	int nv;
};

/* The spot's coverage at squared chord ratio t (render.c's blemish_coverage), the chord
 * between directions from the pearl's centre (spot_point). */
static double blemish_profile(double t)
{
	double u;

	if (t >= 1)
		return 0;
	if (t <= 0.49)
		return 1;
	u = (1 - t) / 0.51;
	return u * u * (3 - 2 * u);
}

/* Where a spot's coverage is taken, as the renderer takes it: on the direction of the point x
 * (from the pearl's centre, mm), with squared chords over the spot's on the unit sphere; on
 * the sphere the point itself, over the spot's chord on the sphere of radius a (the same
 * chord ratio, and the sphere's values as they were). */
static void spot_point(const struct fit *f, const double x[3], double out[3])
{
	double s = f->g.shape == RENDER_SHAPE_SPHERE ? 1 : 1 / sqrt(dot3(x, x));

	for (int k = 0; k < 3; k++)
		out[k] = x[k] * s;
}

/* A window's weighted sums (blemish_fit_at), each value's side by side so that a pixel's
 * values are summed together: the plane's normal matrix G (its lower triangle: Σ w, Σ w dx,
 * Σ w dx², Σ w dy, Σ w dx dy, Σ w dy²), its right sides for X and r, and X·X, X·r, r·r. */
#define BLEMISH_VALUES (3 * PEARL_FIT_MAX_PATTERNS)
struct blemish_sums {
	double g00[BLEMISH_VALUES], g10[BLEMISH_VALUES], g11[BLEMISH_VALUES];
	double g20[BLEMISH_VALUES], g21[BLEMISH_VALUES], g22[BLEMISH_VALUES];
	double x0[BLEMISH_VALUES], x1[BLEMISH_VALUES], x2[BLEMISH_VALUES];
	double r0[BLEMISH_VALUES], r1[BLEMISH_VALUES], r2[BLEMISH_VALUES];
	double xx[BLEMISH_VALUES], xr[BLEMISH_VALUES], rr[BLEMISH_VALUES];
	int used[BLEMISH_VALUES];
};

/* Pixel q0's values (w, r at q0 + o) into the plane's and r's sums at window offset (dx, dy),
 * over every value with data (a value without has w = r = 0, whose terms are 0). */
static void blemish_plane_add(struct blemish_sums *a, const struct blemish_data *bd, size_t q0,
			      double dx, double dy)
{
	const float *wv = bd->wv + q0, *rv = bd->rv + q0;
	int nv = bd->nv;

	for (int o = 0; o < nv; o++) {
		double w = wv[o], r = rv[o], wx = w * dx, wy = w * dy;

		a->r0[o] += w * r;
		a->r1[o] += wx * r;
		a->r2[o] += wy * r;
		a->g00[o] += w;
		a->g10[o] += wx;
		a->g11[o] += wx * dx;
		a->g20[o] += wy;
		a->g21[o] += wy * dx;
		a->g22[o] += wy * dy;
		a->rr[o] += w * r * r;
		a->used[o] += w > 0;
	}
}

/* And its X = T t terms, for a template coverage T > 0 (elsewhere they are 0). */
static void blemish_spot_add(struct blemish_sums *a, const struct blemish_data *bd, size_t q0,
			     double T, double dx, double dy)
{
	const float *wv = bd->wv + q0, *tv = bd->tv + q0, *rv = bd->rv + q0;
	int nv = bd->nv;

	for (int o = 0; o < nv; o++) {
		double w = wv[o], r = rv[o], X = T * tv[o], wx = w * dx, wy = w * dy;

		a->x0[o] += w * X;
		a->x1[o] += wx * X;
		a->x2[o] += wy * X;
		a->xx[o] += w * X * X;
		a->xr[o] += w * X * r;
	}
}

/* The plane's and r's sums do not depend on the template: blemish_scan makes them for every
 * centre at once, separably. Per pixel row, each pixel's sums over the BLEMISH_WIN pixels
 * either side in its row (of the pixels with data, dx from the centre): */
enum { ROW_W, ROW_WX, ROW_WXX, ROW_WR, ROW_WXR, ROW_WRR, ROW_USED, ROW_SUMS };
#define BLEMISH_ROWS (2 * BLEMISH_WIN + 1)

/* The row sums of a ring of BLEMISH_ROWS pixel rows: row y's in slot y mod BLEMISH_ROWS, each
 * [ROW_SUMS][cw][nv]. */
struct blemish_rows {
	double *sum;
	int held[BLEMISH_ROWS]; /* the row each slot holds, −1: none */
	size_t slot_len;
};

static int blemish_rows_init(struct blemish_rows *rw, const struct fit *f,
			     const struct blemish_data *bd)
{
	rw->slot_len = (size_t)ROW_SUMS * f->cw * bd->nv;
	rw->sum = malloc(sizeof(double) * rw->slot_len * BLEMISH_ROWS);
	for (int k = 0; k < BLEMISH_ROWS; k++)
		rw->held[k] = -1;
	return rw->sum ? 0 : -ENOMEM;
}

/* Row y's sums into its slot (unless there already). */
static const double *blemish_row(struct blemish_rows *rw, const struct fit *f,
				 const struct blemish_data *bd, int y)
{
	int nv = bd->nv, k = y % BLEMISH_ROWS;
	double *h = rw->sum + (size_t)k * rw->slot_len;
	size_t plane = (size_t)f->cw * nv;

	if (rw->held[k] == y)
		return h;
	memset(h, 0, sizeof(double) * rw->slot_len);
	for (int x = 0; x < f->cw; x++)
		for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
			int xx = x + dx;
			const float *wv, *rv;
			double *hx = h + (size_t)x * nv;

			if (xx < 0 || xx >= f->cw || !bd->ok[y * f->cw + xx])
				continue;
			wv = bd->wv + (size_t)(y * f->cw + xx) * nv;
			rv = bd->rv + (size_t)(y * f->cw + xx) * nv;
			for (int o = 0; o < nv; o++) {
				double w = wv[o], r = rv[o], wx = w * dx;

				hx[ROW_W * plane + o] += w;
				hx[ROW_WX * plane + o] += wx;
				hx[ROW_WXX * plane + o] += wx * dx;
				hx[ROW_WR * plane + o] += w * r;
				hx[ROW_WXR * plane + o] += wx * r;
				hx[ROW_WRR * plane + o] += w * r * r;
				hx[ROW_USED * plane + o] += w > 0;
			}
		}
	rw->held[k] = y;
	return h;
}

/* Centre (cx, cy)'s plane and r sums over its window from its rows' (dy from the centre);
 * the X terms 0. The same sums as blemish_plane_add's over the window's pixels with data,
 * in another order. */
static void blemish_plane_sums(struct blemish_rows *rw, const struct fit *f,
			       const struct blemish_data *bd, int cx, int cy,
			       struct blemish_sums *a)
{
	int nv = bd->nv;
	size_t plane = (size_t)f->cw * nv;

	memset(a, 0, sizeof(*a));
	for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++) {
		int y = cy + dy;
		const double *h;

		if (y < 0 || y >= f->ch)
			continue;
		h = blemish_row(rw, f, bd, y) + (size_t)cx * nv;
		for (int o = 0; o < nv; o++) {
			double w = h[ROW_W * plane + o], wx = h[ROW_WX * plane + o];
			double wr = h[ROW_WR * plane + o];

			a->g00[o] += w;
			a->g10[o] += wx;
			a->g11[o] += h[ROW_WXX * plane + o];
			a->g20[o] += dy * w;
			a->g21[o] += dy * wx;
			a->g22[o] += dy * dy * w;
			a->r0[o] += wr;
			a->r1[o] += h[ROW_WXR * plane + o];
			a->r2[o] += dy * wr;
			a->rr[o] += h[ROW_WRR * plane + o];
			a->used[o] += (int)h[ROW_USED * plane + o];
		}
	}
}

/* The fit about centre pixel (cx, cy) shifted by (ox, oy) pixels: β̂, σ(β̂) and the share of
 * the residual's squares under the profile (the planes taken out) that the spot's term
 * explains; with window_chi2 (else NULL) the residual's χ² over the window with the planes
 * taken out and no spot; 0, or -1 where the window does not determine β. plane: the
 * centre's plane and r sums made already (blemish_plane_sums; the X terms are added to it in
 * place), or NULL. */
static int blemish_fit_at(const struct fit *f, const struct blemish_data *bd, int cx, int cy,
			  double ox, double oy, struct blemish_sums *plane, double *beta,
			  double *sigma, double *explained, double *window_chi2)
{
	enum { W = 2 * BLEMISH_WIN + 1 };
	double Tw[W * W], J[2][3], sub[4][3], pc[3], a2, sxx = 0, sxr = 0, srr = 0, swin = 0;
	struct blemish_sums own, *acc = plane ? plane : &own;
	int c = cy * f->cw + cx;

	/* the surface's Jacobian per pixel at the centre, by differences */
	for (int d = 0; d < 2; d++) {
		int lo = c, hi = c, span = 0;
		int xl = cx - (d == 0), yl = cy - (d == 1), xh = cx + (d == 0), yh = cy + (d == 1);

		if (xl >= 0 && yl >= 0 && bd->ok[yl * f->cw + xl]) {
			lo = yl * f->cw + xl;
			span++;
		}
		if (xh < f->cw && yh < f->ch && bd->ok[yh * f->cw + xh]) {
			hi = yh * f->cw + xh;
			span++;
		}
		if (!span)
			return -1;
		for (int k = 0; k < 3; k++)
			J[d][k] = (bd->p[3 * hi + k] - bd->p[3 * lo + k]) / span;
	}
	for (int k = 0; k < 3; k++)
		pc[k] = bd->p[3 * c + k] + ox * J[0][k] + oy * J[1][k];
	spot_point(f, pc, pc);
	/* the spot's chord on the unit sphere, 2 sin(α/2), α = radius / a; on the model's sphere
	 * a times that, in mm (spot_point) */
	{
		double ra = f->g.diameter / 2, ch = 2 * sin(BLEMISH_RADIUS_MM / ra / 2);

		if (f->g.shape == RENDER_SHAPE_SPHERE)
			ch *= ra;
		a2 = ch * ch;
	}
	/* the sub-pixels' offsets from a pixel's surface point */
	for (int sy = -1, s = 0; sy <= 1; sy += 2)
		for (int sx = -1; sx <= 1; sx += 2, s++)
			for (int k = 0; k < 3; k++)
				sub[s][k] = 0.25 * (sx * J[0][k] + sy * J[1][k]);
	/* the template: the coverage over each pixel's four sub-pixels (−1: no data) */
	for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
		for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
			int xx = cx + dx, yy = cy + dy, q = yy * f->cw + xx;
			double T = 0;

			if (xx < 0 || yy < 0 || xx >= f->cw || yy >= f->ch || !bd->ok[q]) {
				Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN] = -1;
				continue;
			}
			for (int s = 0; s < 4; s++) {
				double d2 = 0, x[3];

				for (int k = 0; k < 3; k++)
					x[k] = bd->p[3 * q + k] + sub[s][k];
				spot_point(f, x, x);
				for (int k = 0; k < 3; k++)
					d2 += (x[k] - pc[k]) * (x[k] - pc[k]);
				T += 0.25 * blemish_profile(d2 / a2);
			}
			Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN] = T;
		}
	/* per value: X = T t and r regressed on (1, dx, dy); β from what is left of both. The
	 * sums pixel by pixel over every value at once (the values of a pixel adjacent), each
	 * value's in the window's raster order (the plane's and r's the caller's where given);
	 * G's lower triangle (all fit_spd_invert3 reads) */
	if (!plane)
		memset(&own, 0, sizeof(own));
	for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
		for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
			double T = Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN];
			size_t q0 = (size_t)((cy + dy) * f->cw + cx + dx) * bd->nv;

			if (T < 0)
				continue;
			if (!plane)
				blemish_plane_add(acc, bd, q0, dx, dy);
			if (T > 0)
				blemish_spot_add(acc, bd, q0, T, dx, dy);
		}
	for (int o = 0; o < bd->nv; o++) {
		double G[9] = { acc->g00[o], 0, 0, acc->g10[o], acc->g11[o], 0, acc->g20[o],
				acc->g21[o], acc->g22[o] };
		double gx[3] = { acc->x0[o], acc->x1[o], acc->x2[o] };
		double gr[3] = { acc->r0[o], acc->r1[o], acc->r2[o] }, cxp[3] = { 0 }, crp[3] = { 0 };
		double xx = acc->xx[o], xr = acc->xr[o], rr = acc->rr[o], xx_raw;
		int used = acc->used[o];

		/* a plane needs more than three pixels; values the highlight leaves on a few
		 * pixels in a line make G singular */
		if (used < 4 || !(G[0] > 0) || fit_spd_invert3(G))
			continue;
		xx_raw = xx;
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++) {
				cxp[i] += G[i * 3 + j] * gx[j];
				crp[i] += G[i * 3 + j] * gr[j];
			}
		/* the projections' residuals: Σ w X̃ X̃ = Σ w X X − cxᵀ gx, Σ w X̃ r̃ and Σ w r̃ r̃
		 * likewise */
		for (int i = 0; i < 3; i++) {
			xx -= cxp[i] * gx[i];
			xr -= cxp[i] * gr[i];
			rr -= crp[i] * gr[i];
		}
		/* what is left of Σ w X X lies in [0, Σ w X X]: outside it G⁻¹ is rounding's (a
		 * near-singular G that its Cholesky factor passed), and the value says nothing */
		if (!(xx >= 0 && xx <= xx_raw))
			continue;
		sxx += xx;
		sxr += xr;
		swin += rr;
		/* under the profile: the residual less its plane */
		for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
			for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
				double T = Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN], w, r;
				size_t q;

				if (!(T > 0))
					continue;
				q = (size_t)((cy + dy) * f->cw + cx + dx) * bd->nv + o;
				w = bd->wv[q];
				if (!(w > 0))
					continue;
				r = bd->rv[q] - crp[0] - crp[1] * dx - crp[2] * dy;
				srr += w * r * r;
			}
	}
	if (!(sxx > 0))
		return -1;
	*beta = sxr / sxx;
	*sigma = 1 / sqrt(sxx);
	if (window_chi2)
		*window_chi2 = swin;
	/* the spot's own χ² drop, β̂² / σ², against what is left under its profile */
	*explained = srr > 0 ? sxr * sxr / sxx / srr : 1;
	return isfinite(*beta) ? 0 : -1;
}

static int compare_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;

	return (x > y) - (x < y);
}

/* A spot blemish_scan found: its centre pixel and surface point (from the pearl's centre,
 * mm). */
struct blemish_spot {
	int x, y;
	double pos_mm[3];
};

/* What the counting search compares a spot on refilled pixels with (fit_estimate_blemishes):
 * the residuals rv under the pixels' own tilt (blemish_data's layout), the pixels whose tilt
 * was replaced by their surround's (refilled) and their own tilt (tilt, [npx][3]). */
struct blemish_own {
	float *rv;
	const unsigned char *refilled;
	const float *tilt;
};

/* Whether the spot at (x, y) shifted by (sx, sy), of z = β̂/σ on the residuals bd holds (the
 * refilled pixels at their surround's tilt), explains its window better than the pixels' own
 * tilt without a spot. A grain bump's normal is what the per-pixel tilt estimates: with the
 * surround's tilt in its place, its shading misfit is left, and where that dims the lights
 * about as a spot would, the spot's term takes it (β̂ 0.5–0.8 on clean grainy pearls under
 * JPEG, whose block errors made the first pass's candidate); its own tilt explained it. A
 * spot dims every light alike, which no tilt does: the own tilt leaves part of it. So the
 * two models of the window are compared by Mallows' C_p (Mallows 1973, Technometrics 15:
 * 661): the in-sample χ² plus twice the parameter count, in units of the residual's real
 * variance (κ² of the model's),
 *
 *   χ²_spot − z² + 2 κ²  ≤  χ²_own + 2 k κ²,
 *
 * χ² the window's with its planes taken out (blemish_fit_at), z² the spot term's drop, and k
 * = 2 a refilled pixel with a tilt of its own (the tilt's two tangent components, fitted to
 * those very pixels). The same weights, template and signature (bd's) for both. */
static bool blemish_beats_own_tilt(const struct fit *f, const struct blemish_data *bd,
				   const struct blemish_own *own, int x, int y, double sx,
				   double sy, double z, double kappa)
{
	struct blemish_data at_own = *bd;
	double b, s, e, chi2_spot, chi2_own;
	int k = 0;

	for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
		for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
			int xx = x + dx, yy = y + dy;
			const float *t;

			if (xx < 0 || yy < 0 || xx >= f->cw || yy >= f->ch ||
			    !own->refilled[yy * f->cw + xx])
				continue;
			t = own->tilt + (size_t)(yy * f->cw + xx) * 3;
			k += t[0] != 0 || t[1] != 0 || t[2] != 0 ? 2 : 0;
		}
	if (!k)
		return true; /* the window's tilt is its own: nothing to compare */
	at_own.rv = own->rv;
	/* the template and weights of the search's fit, which determined β here */
	if (blemish_fit_at(f, bd, x, y, sx, sy, NULL, &b, &s, &e, &chi2_spot) ||
	    blemish_fit_at(f, &at_own, x, y, sx, sy, NULL, &b, &s, &e, &chi2_own))
		return true;
	return chi2_spot - z * z + 2 * kappa * kappa <= chi2_own + 2 * k * kappa * kappa;
}

/* The search (above): spots with β̂ ≥ beta_min, up to max of them into spots (NULL: none
 * kept); with mark, their pixels leave the final chi-square. *count is every spot found.
 * With rv_out (else NULL) the residuals it searched are handed to the caller (*rv_out, to
 * free); with own (else NULL) a spot must also explain its window better than the pixels'
 * own tilt did (blemish_beats_own_tilt). */
static int blemish_scan(struct fit *f, double zone_cos, double beta_min, double explained_min,
			int mark, float **rv_out, const struct blemish_own *own,
			struct blemish_spot *spots, int max, int *count, double *area_mm2)
{
	struct blemish_data bd = { NULL, NULL, NULL, NULL, NULL, f->P * 3 };
	struct blemish_rows rows = { NULL, { 0 }, 0 };
	float *z = malloc(sizeof(float) * (size_t)f->npx), *sg = malloc(sizeof(float) * (size_t)f->npx);
	float *az = malloc(sizeof(float) * (size_t)f->npx);
	unsigned char *zone = calloc((size_t)f->npx, 1);
	double area = 0, kappa = 1;
	int n = 0, nz = 0, err = 0;

	bd.p = calloc((size_t)f->npx * 3, sizeof(float));
	bd.ok = calloc((size_t)f->npx, 1);
	bd.tv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	bd.rv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	bd.wv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	if (!z || !sg || !az || !zone || !bd.p || !bd.ok || !bd.tv || !bd.rv || !bd.wv) {
		err = -ENOMEM;
		goto out;
	}
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], good = 0;
		double d2 = 0, v[3], nv, stt = 0;
		const float *ng = f->ngeo + (size_t)i * 3;

		if (!f->region[px] || f->smp[i].coverage < 1)
			continue;
		for (int k = 0; k < 3; k++) {
			v[k] = f->cam.pos[k] - (f->g.pos[k] + f->smp[i].pos_mm[k]);
			d2 += v[k] * v[k];
			bd.p[3 * px + k] = f->smp[i].pos_mm[k];
		}
		nv = (ng[0] * v[0] + ng[1] * v[1] + ng[2] * v[2]) / sqrt(d2);
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				size_t q = ((size_t)p * f->npx + i) * 3 + c;
				size_t u = (size_t)px * bd.nv + p * 3 + c;
				double m, t, spec, iv, bgpart = (1 - f->smp[i].coverage) * f->bg[p][c];

				if (!(f->w[o] > 0))
					continue;
				m = fit_model_value(f, p, px, c);
				spec = f->F[p] * f->smp[i].coverage *
				       (f->phl[q] * f->x[5] + f->pb[q] * f->x[4]);
				t = BLEMISH_GREY * f->F[p] * f->smp[i].coverage * f->pd[q] - (m - bgpart);
				iv = 1 / (1 / f->w[o] + fit_texture_variance(f, q) +
					  BLEMISH_SPEC_REL * BLEMISH_SPEC_REL * spec * spec);
				bd.tv[u] = (float)t;
				bd.rv[u] = (float)(f->y[o] - m);
				bd.wv[u] = (float)iv;
				stt += iv * t * t;
				good++;
			}
		bd.ok[px] = 2 * good >= 3 * f->P && stt > 0;
		if (bd.ok[px] && nv >= zone_cos) {
			double depth = sqrt(d2), side = f->pitch_r * depth / f->cam.focal_mm;

			zone[px] = 1;
			az[px] = (float)(side * side / nv); /* the pixel's footprint on the surface */
		}
	}
	/* every centre with data: z and σ (outside the zone too: a spot centred outside is a
	 * peak there, not in the zone next to it); the centres' plane sums from their rows'
	 * (fit_post_direct: each window's own, as blemish_fit_at sums them) */
	err = blemish_rows_init(&rows, f, &bd);
	if (err)
		goto out;
	for (int px = 0; px < f->npx; px++) {
		struct blemish_sums plane;
		double b, s, e;

		z[px] = NAN;
		if (!bd.ok[px])
			continue;
		if (!fit_post_direct)
			blemish_plane_sums(&rows, f, &bd, px % f->cw, px / f->cw, &plane);
		if (blemish_fit_at(f, &bd, px % f->cw, px / f->cw, 0, 0,
				   fit_post_direct ? NULL : &plane, &b, &s, &e, NULL)) {
			zone[px] = 0;
			continue;
		}
		z[px] = (float)(b / s);
		sg[px] = (float)s;
		nz += zone[px];
	}
	/* κ: the spread of z over the zone, spots being few */
	if (nz > 20) {
		float *a = malloc(sizeof(float) * (size_t)nz);
		int k = 0;

		if (!a) {
			err = -ENOMEM;
			goto out;
		}
		for (int px = 0; px < f->npx; px++)
			if (zone[px])
				a[k++] = fabsf(z[px]);
		qsort(a, (size_t)k, sizeof(float), compare_float);
		kappa = fmax(1, 1.4826 * a[k / 2]);
		free(a);
	}
	for (int px = 0; px < f->npx; px++) {
		if (zone[px] && BLEMISH_Z * kappa * sg[px] <= BLEMISH_SEEN)
			area += az[px];
		else
			zone[px] = 0;
	}
	/* the spots: local maxima of z (over every pixel with data) in the usable zone that pass
	 * the tests */
	for (int y = 0; y < f->ch; y++)
		for (int x = 0; x < f->cw; x++) {
			int px = y * f->cw + x, peak = 1;
			double b = 0, s = 1, e = 0, best = -INFINITY, sx = 0, sy = 0;

			if (!zone[px] || !(z[px] >= 0.5 * BLEMISH_Z * kappa))
				continue;
			for (int dy = -BLEMISH_SEP; dy <= BLEMISH_SEP && peak; dy++)
				for (int dx = -BLEMISH_SEP; dx <= BLEMISH_SEP && peak; dx++) {
					int xx = x + dx, yy = y + dy, q;

					if ((!dx && !dy) || xx < 0 || yy < 0 || xx >= f->cw ||
					    yy >= f->ch)
						continue;
					q = yy * f->cw + xx;
					/* ties go to the first in raster order */
					if (z[q] > z[px] || (z[q] == z[px] && q < px))
						peak = 0;
				}
			if (!peak)
				continue;
			/* the centre within the pixel: the best of a 3 × 3 grid of shifts */
			for (int oy = -1; oy <= 1; oy++)
				for (int ox = -1; ox <= 1; ox++) {
					double bb, ss, ee;

					if (blemish_fit_at(f, &bd, x, y, ox / 3.0, oy / 3.0, NULL, &bb, &ss,
							   &ee, NULL) == 0 &&
					    bb / ss > best) {
						best = bb / ss;
						b = bb;
						s = ss;
						e = ee;
						sx = ox / 3.0;
						sy = oy / 3.0;
					}
				}
			if (!(b >= beta_min && b <= BLEMISH_BETA_MAX &&
			      e >= explained_min && b / s >= BLEMISH_Z * kappa))
				continue;
			if (own && !blemish_beats_own_tilt(f, &bd, own, x, y, sx, sy, b / s, kappa))
				continue;
			if (spots && n < max) {
				spots[n].x = x;
				spots[n].y = y;
				for (int k = 0; k < 3; k++)
					spots[n].pos_mm[k] = bd.p[3 * px + k];
			}
			n++;
			if (!mark)
				continue;
			/* the spot's pixels leave the final chi-square: the smooth model has no
			 * spots */
			for (int dy = -2; dy <= 2; dy++)
				for (int dx = -2; dx <= 2; dx++) {
					int xx = x + dx, yy = y + dy;

					if (xx >= 0 && yy >= 0 && xx < f->cw && yy < f->ch &&
					    dx * dx + dy * dy <= 5)
						f->excl[yy * f->cw + xx] = 1;
				}
			f->static_gen++; /* fit_solve_linear's rows leave them out */
		}
	*count = n;
	*area_mm2 = area;
	if (rv_out) {
		*rv_out = bd.rv;
		bd.rv = NULL;
	}
out:
	free(rows.sum);
	free(bd.p);
	free(bd.ok);
	free(bd.tv);
	free(bd.rv);
	free(bd.wv);
	free(z);
	free(sg);
	free(az);
	free(zone);
	return err;
}

/* The per-pixel tilt (fit_tilt_step) takes up part of a spot's dimming — the spot's pixels fit
 * the tilt that best darkens their lights, smoothed onto the surround — so a spot on a grainy
 * pearl came out at β̂ ≈ 0.2–0.4 (and a low share explained), below BLEMISH_BETA_MIN, where a
 * heavy grain's blob of a spot's size comes out too (bench_grade 60 none 2024: 3 central
 * spots on light grain missed; a floor of 0.2 read a clean pearl of grain 0.85 as spotted).
 * So with a tilt estimate a first search takes candidates down to BLEMISH_CAND_BETA_MIN and
 * BLEMISH_CAND_EXPLAINED; their pixels (those whose surface point lies within the spot's
 * radius plus BLEMISH_MASK_MARGIN_PX of the candidate's: the smoothing's reach) get their
 * surround's tilt instead of their own (inverse squared distance over the estimated pixels
 * up to BLEMISH_FILL_PX beyond), and with the images rendered again the search that counts
 * sees a spot's whole signature (β̂ ≈ 1, the spot left out of the tilt's fit) and a grain
 * blob its own unexplained tilt, which a spot's term does not explain — or, where it dims the
 * lights about as a spot would, explains less well than the blob's own tilt did
 * (blemish_beats_own_tilt, which the search that counts applies to spots on refilled pixels).
 * The candidates the second search does not confirm (no spot within BLEMISH_SEP pixels) get
 * their own tilt back, so the chi-square is the estimate's. */
#define BLEMISH_CAND_BETA_MIN 0.15
#define BLEMISH_CAND_EXPLAINED 0.1
#define BLEMISH_MASK_MARGIN_PX 1.5
#define BLEMISH_FILL_PX 3
#define BLEMISH_CAND_MAX 64

/* How far a spot about the surface point p (from the centre, mm; outward normal nrm) reaches
 * on the surface over its radius on the sphere: 1 on the sphere; on a spheroid the spot is a
 * cone of directions of half-angle α = radius / a (spot_point), and the body of revolution's
 * point r(u) u moves √(r² + r'²) = r / (n·u) a unit of angle, so (|p| / a) / (n·û) (n·û held
 * at 0.5 or more, the limb's). */
static double spot_reach_scale(const struct fit *f, const float p[3], const float nrm[3])
{
	double r, nu;

	if (f->g.shape == RENDER_SHAPE_SPHERE)
		return 1;
	r = sqrt((double)p[0] * p[0] + (double)p[1] * p[1] + (double)p[2] * p[2]);
	nu = r > 0 ? (nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2]) / r : 1;
	return r / (f->g.diameter / 2) / fmax(nu, 0.5);
}

/* Set mask[px] = 1 for the pixels of spots sp[0..n) (their surface points within the
 * spot's radius on the surface, spot_reach_scale, plus the margin of the spot's); returns how
 * many it set. */
static int blemish_mask(const struct fit *f, const struct blemish_spot *sp, int n,
			unsigned char *mask)
{
	int set = 0;

	for (int k = 0; k < n; k++) {
		int ik = f->pix_smp[sp[k].y * f->cw + sp[k].x];
		double scale = ik < 0 ? 1 : spot_reach_scale(f, f->smp[ik].pos_mm, f->smp[ik].normal);
		double reach = BLEMISH_RADIUS_MM * scale + BLEMISH_MASK_MARGIN_PX * f->mm_per_px_r;
		int win = (int)ceil(reach / f->mm_per_px_r) + 1;

		for (int dy = -win; dy <= win; dy++)
			for (int dx = -win; dx <= win; dx++) {
				int x = sp[k].x + dx, y = sp[k].y + dy, i;
				double d2 = 0;

				if (x < 0 || y < 0 || x >= f->cw || y >= f->ch)
					continue;
				i = f->pix_smp[y * f->cw + x];
				if (i < 0 || mask[y * f->cw + x])
					continue;
				for (int c = 0; c < 3; c++) {
					double e = f->smp[i].pos_mm[c] - sp[k].pos_mm[c];

					d2 += e * e;
				}
				if (d2 <= reach * reach) {
					mask[y * f->cw + x] = 1;
					set++;
				}
			}
	}
	return set;
}

/* The masked pixels' tilt from the estimated pixels about them: inverse squared distance
 * within the mask's reach plus BLEMISH_FILL_PX (zero where none). */
static int blemish_fill(struct fit *f, const unsigned char *mask)
{
	int r = (int)ceil((BLEMISH_RADIUS_MM + BLEMISH_MASK_MARGIN_PX * f->mm_per_px_r) /
			  f->mm_per_px_r) + 1 + BLEMISH_FILL_PX;
	float *out = malloc(sizeof(float) * 3 * (size_t)f->npx);

	if (!out)
		return -ENOMEM;
	for (int px = 0; px < f->npx; px++) {
		int x = px % f->cw, y = px / f->cw;
		double acc[3] = { 0, 0, 0 }, wsum = 0;

		if (!mask[px])
			continue;
		for (int dy = -r; dy <= r; dy++)
			for (int dx = -r; dx <= r; dx++) {
				int xx = x + dx, yy = y + dy, q;
				const float *t;
				double wk;

				if (xx < 0 || yy < 0 || xx >= f->cw || yy >= f->ch)
					continue;
				q = yy * f->cw + xx;
				t = f->tilt + (size_t)q * 3;
				if (mask[q] || (t[0] == 0 && t[1] == 0 && t[2] == 0))
					continue;
				wk = 1.0 / (dx * dx + dy * dy);
				for (int c = 0; c < 3; c++)
					acc[c] += wk * t[c];
				wsum += wk;
			}
		for (int c = 0; c < 3; c++)
			out[(size_t)px * 3 + c] = wsum > 0 ? (float)(acc[c] / wsum) : 0;
	}
	for (int px = 0; px < f->npx; px++)
		if (mask[px])
			memcpy(f->tilt + (size_t)px * 3, out + (size_t)px * 3, sizeof(float) * 3);
	free(out);
	return 0;
}

/* The spots (count) in the usable zone of area_mm2; untilt: with the candidates' tilt
 * taken out first (above). */
int fit_estimate_blemishes(struct fit *f, double zone_cos, bool untilt, int *count,
		       double *area_mm2)
{
	struct blemish_spot cand[BLEMISH_CAND_MAX], found[BLEMISH_CAND_MAX];
	struct blemish_own own = { NULL, NULL, NULL };
	unsigned char *mask = NULL, *spot = NULL;
	float *keep = NULL;
	int nc = 0, nf, restored = 0, err = 0;

	if (untilt)
		err = blemish_scan(f, zone_cos, BLEMISH_CAND_BETA_MIN, BLEMISH_CAND_EXPLAINED, 0,
				   &own.rv, NULL, cand, BLEMISH_CAND_MAX, &nc, area_mm2);
	if (err)
		return err;
	if (untilt && !nc && !fit_post_direct) {
		/* no candidate: the search that counts, on the same residuals with stricter
		 * tests, finds none either (and the same zone) */
		*count = 0;
		free(own.rv);
		return 0;
	}
	nc = nc < BLEMISH_CAND_MAX ? nc : BLEMISH_CAND_MAX;
	if (nc) {
		mask = calloc((size_t)f->npx, 1);
		keep = malloc(sizeof(float) * 3 * (size_t)f->npx);
		if (!mask || !keep) {
			err = -ENOMEM;
			goto out;
		}
		memcpy(keep, f->tilt, sizeof(float) * 3 * (size_t)f->npx);
		blemish_mask(f, cand, nc, mask);
		err = blemish_fill(f, mask);
		if (!err)
			err = fit_tilt_render(f);
		if (err)
			goto out;
	}
	own.refilled = mask;
	own.tilt = keep;
	err = blemish_scan(f, zone_cos, BLEMISH_BETA_MIN, BLEMISH_EXPLAINED, 1, NULL,
			   nc ? &own : NULL, found, BLEMISH_CAND_MAX, count, area_mm2);
	if (err || !nc)
		goto out;
	nf = *count < BLEMISH_CAND_MAX ? *count : BLEMISH_CAND_MAX;
	/* the unconfirmed candidates' own tilt back (but not where a spot's mask reaches) */
	spot = calloc((size_t)f->npx, 1);
	if (!spot) {
		err = -ENOMEM;
		goto out;
	}
	blemish_mask(f, found, nf, spot);
	memset(mask, 0, (size_t)f->npx);
	for (int k = 0; k < nc; k++) {
		int confirmed = 0;

		for (int j = 0; j < nf && !confirmed; j++)
			confirmed = abs(found[j].x - cand[k].x) <= BLEMISH_SEP &&
				    abs(found[j].y - cand[k].y) <= BLEMISH_SEP;
		if (!confirmed)
			blemish_mask(f, &cand[k], 1, mask);
	}
	for (int px = 0; px < f->npx; px++)
		if (mask[px] && !spot[px]) {
			memcpy(f->tilt + (size_t)px * 3, keep + (size_t)px * 3, sizeof(float) * 3);
			restored++;
		}
	if (restored)
		err = fit_tilt_render(f);
out:
	free(mask);
	free(spot);
	free(keep);
	free(own.rv);
	return err;
}
