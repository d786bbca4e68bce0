/* The lighting search (plan_search.h). */
#include "plan_search.h"

#include <errno.h>
#include <math.h>
#include <nlopt.h>
#include <stdlib.h>
#include <string.h>

#include "rng.h"

#define MAX_MOVES 4096
#define IMPROVE_REL 1e-6

void plan_search_options_default(struct plan_search_options *o)
{
	memset(o, 0, sizeof(*o));
	o->max_patterns = 4;
	o->budget_us = 29000;
	o->min_exposure_us = 10;
	o->max_exposure_us = 1e6;
	o->seed = 1;
	o->restarts = 3;
	o->max_steps = 64;
	o->continuous_evals = 400;
}

void plan_search_trace_free(struct plan_search_trace *t)
{
	free(t->objective);
	free(t->stage);
	memset(t, 0, sizeof(*t));
}

static void trace_add(struct plan_search_trace *t, double best, int stage)
{
	if (!t)
		return;
	if (t->count == t->cap) {
		int cap = t->cap ? 2 * t->cap : 1024;
		double *o = realloc(t->objective, (size_t)cap * sizeof(*o));
		unsigned char *s;

		if (!o)
			return;
		t->objective = o;
		s = realloc(t->stage, (size_t)cap);
		if (!s)
			return;
		t->stage = s;
		t->cap = cap;
	}
	t->objective[t->count] = best;
	t->stage[t->count] = (unsigned char)stage;
	t->count++;
}

int plan_allocate_exposures(const struct plan_problem *pb, const struct plan_search_options *o,
			    struct plan *plan, const double *u)
{
	int K = plan->pattern_count, order[PLAN_MAX_PATTERNS], n;
	double cap[PLAN_MAX_PATTERNS], w[PLAN_MAX_PATTERNS], extra, wsum = 0;

	if (K < 1)
		return -ERANGE;
	extra = o->budget_us - K * (pb->settle_us + o->min_exposure_us);
	if (extra < 0)
		return -ERANGE;
	for (int k = 0; k < K; k++) {
		cap[k] = fmin(plan_pattern_exposure_cap_us(pb, plan->drive[k]), o->max_exposure_us);
		if (cap[k] < o->min_exposure_us)
			return -ERANGE;
		w[k] = u ? u[k] : 1.0;
		if (!(w[k] > 0))
			w[k] = 1e-9;
		wsum += w[k];
		order[k] = k;
	}
	/* e_k = min + min(cap_k − min, λ w_k), Σ_k (e_k − min) = extra unless all capped:
	 * fill in order of (cap − min) / w, the first to cap first */
	for (int i = 1; i < K; i++)
		for (int j = i; j > 0; j--) {
			int a = order[j - 1], b = order[j];

			if ((cap[a] - o->min_exposure_us) * w[b] >
			    (cap[b] - o->min_exposure_us) * w[a]) {
				order[j - 1] = b;
				order[j] = a;
			}
		}
	n = 0;
	for (; n < K; n++) {
		int k = order[n];
		double room = cap[k] - o->min_exposure_us;

		if (room * wsum > extra * w[k])
			break;
		plan->exposure_us[k] = cap[k];
		extra -= room;
		wsum -= w[k];
	}
	for (int i = n; i < K; i++) {
		int k = order[i];

		plan->exposure_us[k] = o->min_exposure_us + (wsum > 0 ? extra * w[k] / wsum : 0);
	}
	return 0;
}

/* The search's merit: the bound plus an exact penalty on a direction share below the
 * problem's least (plan_directions.h), DIRECTION_PENALTY per unit of shortfall — far above
 * any difference of bounds (class widths, 10⁻³–3), so a plan short of three directions
 * loses to any that has them, while the greedy steps from one pattern still see the
 * shortfall shrink as directions are added. */
#define DIRECTION_PENALTY 1e3
/* the final plan may fall this far short (rounding; the penalty makes more cost 1) */
#define DIRECTION_SHARE_TOL 1e-3

static double merit(const struct plan_problem *pb, const struct plan_eval *e)
{
	double short_by = pb->min_direction_share - e->direction_share;

	return e->objective + (short_by > 0 ? DIRECTION_PENALTY * short_by : 0);
}

/* ---- the combinatorial phase --------------------------------------------------------------- */

/* A plan as on-sets (every drive 1). */
struct masks {
	int count;
	uint64_t m[PLAN_MAX_PATTERNS];
};

static void masks_to_plan(const struct plan_problem *pb, const struct masks *ms, struct plan *pl)
{
	memset(pl, 0, sizeof(*pl));
	pl->pattern_count = ms->count;
	for (int k = 0; k < ms->count; k++)
		for (int l = 0; l < pb->led_count; l++)
			pl->drive[k][l] = (ms->m[k] >> l) & 1 ? 1.0 : 0.0;
}

struct search {
	const struct plan_problem *pb;
	const struct plan_search_options *o;
	struct plan_search_trace *trace;
	double best_seen;
	int evals;
	struct plan *plans;       /* MAX_MOVES scratch */
	struct plan_eval *evs;
	struct masks *moves;
};

/* Score candidate on-sets (exposures by the rule); infeasible ones get INFINITY. */
static int score(struct search *s, const struct masks *cand, int n, double *obj, int stage)
{
	int feasible[MAX_MOVES], nf = 0, ret;

	for (int i = 0; i < n; i++) {
		struct plan *pl = &s->plans[nf];

		masks_to_plan(s->pb, &cand[i], pl);
		obj[i] = INFINITY;
		feasible[i] = -1;
		if (plan_allocate_exposures(s->pb, s->o, pl, NULL))
			continue;
		feasible[i] = nf++;
	}
	ret = plan_evaluate(s->pb, s->plans, nf, s->evs, NULL);
	if (ret)
		return ret;
	for (int i = 0; i < n; i++) {
		if (feasible[i] < 0)
			continue;
		obj[i] = merit(s->pb, &s->evs[feasible[i]]);
		s->evals++;
		if (obj[i] < s->best_seen)
			s->best_seen = obj[i];
		trace_add(s->trace, s->best_seen, stage);
	}
	return 0;
}

static int popcount64(uint64_t x)
{
	int n = 0;

	for (; x; x &= x - 1)
		n++;
	return n;
}

/* Every move from ms, in a fixed order. */
static int gen_moves(const struct search *s, const struct masks *ms, struct masks *out)
{
	int L = s->pb->led_count, K = s->o->max_patterns, n = 0;
	uint64_t all = L == 64 ? ~0ull : (1ull << L) - 1;

#define PUSH(expr)                                     \
	do {                                           \
		if (n < MAX_MOVES) {                   \
			out[n] = *ms;                  \
			expr;                          \
			n++;                           \
		}                                      \
	} while (0)

	if (ms->count < K)
		for (int l = 0; l < L; l++)
			PUSH((out[n].m[out[n].count++] = 1ull << l));
	for (int k = 0; k < ms->count; k++) {
		uint64_t m = ms->m[k];

		for (int l = 0; l < L; l++) {
			if (!((m >> l) & 1))
				PUSH((out[n].m[k] |= 1ull << l));
			else if (popcount64(m) > 1)
				PUSH((out[n].m[k] &= ~(1ull << l)));
		}
		for (int l = 0; l < L; l++) {
			if (!((m >> l) & 1))
				continue;
			for (int l2 = 0; l2 < L; l2++)
				if (!((m >> l2) & 1) && ((all >> l2) & 1))
					PUSH((out[n].m[k] = (m & ~(1ull << l)) | (1ull << l2)));
		}
		if (ms->count > 1 && n < MAX_MOVES) {
			out[n] = *ms;
			for (int j = k; j + 1 < out[n].count; j++)
				out[n].m[j] = out[n].m[j + 1];
			out[n].count--;
			n++;
		}
	}
#undef PUSH
	return n;
}

/* Local search from ms (in place) to a local optimum; *obj its objective. */
static int local_search(struct search *s, struct masks *ms, double *obj, int stage,
			const char *label)
{
	double *o = malloc(MAX_MOVES * sizeof(double));
	int ret = 0;

	if (!o)
		return -ENOMEM;
	if (ms->count) {
		ret = score(s, ms, 1, obj, stage);
		if (ret)
			goto out;
	} else {
		*obj = INFINITY;
	}
	for (int step = 0; step < s->o->max_steps; step++) {
		int n = gen_moves(s, ms, s->moves), best = -1;

		ret = score(s, s->moves, n, o, stage);
		if (ret)
			goto out;
		for (int i = 0; i < n; i++)
			if (o[i] < (best < 0 ? *obj : o[best]) &&
			    (isinf(*obj) || o[i] < *obj - IMPROVE_REL * fabs(*obj)))
				best = i;
		if (best < 0)
			break;
		*ms = s->moves[best];
		*obj = o[best];
		if (s->o->progress)
			s->o->progress(s->o->user, label, step + 1, *obj);
	}
out:
	free(o);
	return ret;
}

static void random_masks(struct rng *r, int L, int K, struct masks *ms)
{
	memset(ms, 0, sizeof(*ms));
	ms->count = 1 + (int)(rng_uniform(r) * K);
	if (ms->count > K)
		ms->count = K;
	for (int k = 0; k < ms->count; k++) {
		int on = 1 + (int)(rng_uniform(r) * 3);

		for (int i = 0; i < on; i++) {
			int l = (int)(rng_uniform(r) * L);

			ms->m[k] |= 1ull << (l < L ? l : L - 1);
		}
	}
}

/* ---- the continuous phase ------------------------------------------------------------------- */

struct cont {
	struct search *s;
	struct masks ms;
	int nx;
	int led[PLAN_MAX_PATTERNS * PLAN_MAX_LEDS], pat[PLAN_MAX_PATTERNS * PLAN_MAX_LEDS];
	int err;
};

static int cont_plan(const struct cont *c, const double *x, struct plan *pl)
{
	double u[PLAN_MAX_PATTERNS];
	int nd = c->nx - c->ms.count;

	memset(pl, 0, sizeof(*pl));
	pl->pattern_count = c->ms.count;
	for (int i = 0; i < nd; i++)
		pl->drive[c->pat[i]][c->led[i]] = fmin(1.0, fmax(0.0, x[i]));
	for (int k = 0; k < c->ms.count; k++)
		u[k] = x[nd + k];
	return plan_allocate_exposures(c->s->pb, c->s->o, pl, u);
}

static double cont_objective(unsigned n, const double *x, double *grad, void *data)
{
	struct cont *c = data;
	struct search *s = c->s;
	struct plan pl;
	struct plan_eval e;
	double f;
	int ret, ok;

	(void)n;
	(void)grad;
	/* every rank runs the same NLopt path, so every rank takes part in each reduce: the
	 * feasibility test is the same everywhere */
	ok = !cont_plan(c, x, &pl);
	if (!ok)
		return 1e300;
	ret = plan_evaluate(s->pb, &pl, 1, &e, NULL);
	if (ret) {
		c->err = ret;
		return 1e300;
	}
	s->evals++;
	f = merit(s->pb, &e);
	if (f < s->best_seen)
		s->best_seen = f;
	trace_add(s->trace, s->best_seen, 2);
	return f;
}

static int continuous(struct search *s, const struct masks *ms, struct plan *out, double *obj)
{
	struct cont c = { .s = s, .ms = *ms };
	double x[PLAN_MAX_PATTERNS * (PLAN_MAX_LEDS + 1)], lb[PLAN_MAX_PATTERNS * (PLAN_MAX_LEDS + 1)];
	double ub[PLAN_MAX_PATTERNS * (PLAN_MAX_LEDS + 1)], f = INFINITY;
	nlopt_opt opt;
	int nd = 0;

	for (int k = 0; k < ms->count; k++)
		for (int l = 0; l < s->pb->led_count; l++)
			if ((ms->m[k] >> l) & 1) {
				c.pat[nd] = k;
				c.led[nd] = l;
				x[nd] = 1.0;
				lb[nd] = 0.0;
				ub[nd] = 1.0;
				nd++;
			}
	for (int k = 0; k < ms->count; k++) {
		x[nd + k] = 1.0;
		lb[nd + k] = 0.05;
		ub[nd + k] = 1.0;
	}
	c.nx = nd + ms->count;
	opt = nlopt_create(NLOPT_LN_SBPLX, (unsigned)c.nx);
	if (!opt)
		return -ENOMEM;
	nlopt_set_lower_bounds(opt, lb);
	nlopt_set_upper_bounds(opt, ub);
	nlopt_set_min_objective(opt, cont_objective, &c);
	nlopt_set_maxeval(opt, s->o->continuous_evals);
	nlopt_set_xtol_rel(opt, 1e-4);
	nlopt_set_ftol_rel(opt, 1e-7);
	nlopt_set_initial_step1(opt, 0.2);
	nlopt_optimize(opt, x, &f);
	nlopt_destroy(opt);
	if (c.err)
		return c.err;
	if (cont_plan(&c, x, out))
		return -ERANGE;
	*obj = f;
	return 0;
}

/* ---- the whole search ------------------------------------------------------------------------ */

int plan_search(const struct plan_problem *pb, const struct plan_search_options *o,
		struct plan *best, struct plan_eval *best_eval, struct plan_search_trace *trace)
{
	struct search s = { .pb = pb, .o = o, .trace = trace, .best_seen = INFINITY };
	struct masks cur, top;
	double obj, top_obj = INFINITY;
	int ret;

	if (o->max_patterns < 1 || o->max_patterns > PLAN_MAX_PATTERNS || pb->led_count < 1 ||
	    pb->led_count > PLAN_MAX_LEDS || !(o->budget_us > 0) || !(o->min_exposure_us > 0) ||
	    !(o->max_exposure_us >= o->min_exposure_us) || o->restarts < 0 || o->max_steps < 1 ||
	    o->continuous_evals < 0 || !(pb->min_direction_share >= 0) ||
	    pb->min_direction_share > 1 || (pb->min_direction_share > 0 && o->max_patterns < 3))
		return -EINVAL;
	s.plans = malloc(MAX_MOVES * sizeof(*s.plans));
	s.evs = malloc(MAX_MOVES * sizeof(*s.evs));
	s.moves = malloc(MAX_MOVES * sizeof(*s.moves));
	ret = -ENOMEM;
	if (!s.plans || !s.evs || !s.moves)
		goto out;

	memset(&cur, 0, sizeof(cur));
	ret = local_search(&s, &cur, &obj, 0, "greedy");
	if (ret)
		goto out;
	top = cur;
	top_obj = obj;
	for (int r = 0; r < o->restarts; r++) {
		struct rng rng;

		rng_stream(&rng, o->seed, (uint64_t)r);
		random_masks(&rng, pb->led_count, o->max_patterns, &cur);
		ret = local_search(&s, &cur, &obj, 1, "restart");
		if (ret)
			goto out;
		if (obj < top_obj) {
			top = cur;
			top_obj = obj;
		}
	}
	if (isinf(top_obj)) {
		ret = -ERANGE;
		goto out;
	}
	masks_to_plan(pb, &top, best);
	ret = plan_allocate_exposures(pb, o, best, NULL);
	if (ret)
		goto out;
	if (o->continuous_evals > 0) {
		struct plan cp;
		double cobj;

		ret = continuous(&s, &top, &cp, &cobj);
		if (ret)
			goto out;
		if (cobj < top_obj) {
			/* LEDs the optimiser turned (nearly) off are off */
			int kept = 0;

			for (int k = 0; k < cp.pattern_count; k++) {
				bool any = false;

				for (int l = 0; l < pb->led_count; l++) {
					if (cp.drive[k][l] < 1e-3)
						cp.drive[k][l] = 0;
					any |= cp.drive[k][l] > 0;
				}
				if (!any)
					continue; /* a pattern lighting nothing is dropped */
				memmove(cp.drive[kept], cp.drive[k], sizeof(cp.drive[k]));
				cp.exposure_us[kept] = cp.exposure_us[k];
				kept++;
			}
			cp.pattern_count = kept;
			*best = cp;
		}
		if (o->progress)
			o->progress(o->user, "continuous", s.evals, fmin(cobj, top_obj));
	}
	ret = plan_evaluate(pb, best, 1, best_eval, NULL);
	if (!ret && (isinf(best_eval->objective) ||
		     best_eval->direction_share < pb->min_direction_share - DIRECTION_SHARE_TOL))
		ret = -ERANGE;
out:
	free(s.plans);
	free(s.evs);
	free(s.moves);
	return ret;
}
