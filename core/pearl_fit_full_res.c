/* The grain's tilt and the roughness again at the frames' full resolution, from the fit's
 * state at its downsample. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <math.h>
#include <string.h>

/* tilt steps at full resolution, each followed by the roughness search (two read the luster
 * as three did, docs/model.md) */
#define FULL_RES_STEPS 2

/* At the fit's downsample (2) the grain's tilt is one value a 2 × 2 block of the frames, and
 * what the tilt leaves within a block broadens the highlight: the κ the truth implies
 * (m_fit² = m² + 2 (κ σ_t)², fit_run) is 0.55–0.63 rms, sd 0.3, and its tail reads the luster
 * a class too rough. Here a second fit h at downsample 1 takes f's state — the geometry, the
 * nacre entry, the body, the roughness and blur, f's tilt on each of its full-resolution
 * pixels — and runs FULL_RES_STEPS tilt steps, each followed by the roughness search, over the
 * whole pearl (the linear parameters solved at each evaluation, robust as f is). On the
 * highlight's pixels alone, the rest held, the roughness hardly moved (docs/model.md).
 * Returns 0 with h's *ln_m and *growth, 1 when the fit is at full resolution already, or an
 * error; h's evaluations count as f's. */
int fit_grain_full_res(struct fit *f, const struct pearl_fit_input *in, double *ln_m,
		   double *growth)
{
	struct pearl_fit_options opt = *f->opt;
	struct fit h;
	struct geom g0;
	int err;

	if (f->ds < 2)
		return 1;
	memset(&h, 0, sizeof(h));
	opt.downsample = 1;
	h.rig = f->rig;
	h.bank = f->bank;
	h.opt = &opt;
	err = fit_setup(&h, in, &g0);
	if (err)
		goto out;
	/* f's tilt on each full-resolution pixel of its block */
	for (int j = 0; j < h.ch; j++)
		for (int i = 0; i < h.cw; i++) {
			int a = (h.x0 + i) / f->ds - f->x0, b = (h.y0 + j) / f->ds - f->y0;

			if (a >= 0 && b >= 0 && a < f->cw && b < f->ch)
				memcpy(h.tilt + ((size_t)j * h.cw + i) * 3,
				       f->tilt + ((size_t)b * f->cw + a) * 3, 3 * sizeof(float));
		}
	h.g = f->g;
	h.ln_m = f->ln_m;
	h.growth = f->growth;
	memcpy(h.body, f->body, sizeof(h.body));
	memcpy(h.chroma, f->chroma, sizeof(h.chroma));
	h.body_max = f->body_max;
	h.entry = f->entry;
	h.nlin = f->nlin;
	h.robust = f->robust;
	err = fit_tilt_render(&h);
	for (int it = 0; !err && it < FULL_RES_STEPS; it++) {
		double var, chi;
		long n;

		/* the search's first evaluation solves the step's images */
		err = fit_tilt_step_unsolved(&h, true, &var, &n);
		if (!err)
			err = fit_search_specular(&h, h.ln_m, h.growth, opt.max_evaluations / 3,
						  0, &chi);
	}
	if (!err) {
		*ln_m = h.ln_m;
		*growth = h.growth;
	}
out:
	f->evals += h.evals;
	fit_free(&h);
	return err;
}
