/* The lighting search (issue 7): which LEDs are on in each pattern and how many patterns
 * (1..K), by a combinatorial local search; the power of each LED that is on and the share of
 * the capture time of each pattern, by NLopt. Every candidate is scored by plan_evaluate
 * (plan_fisher.h): no renders.
 *
 * Exposures follow from the time budget and the saturation constraint: pattern k gets
 * e_k = min(cap_k, λ u_k), cap_k the exposure that brings the saturation pearls' brightest
 * entry to the saturation level (plan_pattern_exposure_cap_us), u_k its time weight (1 in the
 * combinatorial phase), λ such that Σ_k (e_k + settle) = budget unless every pattern is at its
 * cap. More exposure never loses information (J² ∝ g², var ∝ g), so the budget is spent.
 *
 * Combinatorial phase: from the empty plan, greedy steps take the best of every move — add a
 * one-LED pattern, add an LED to a pattern, remove an LED or a pattern, swap an LED in a
 * pattern for one that is off — until none improves; then the same local search from
 * `restarts` random plans drawn from rng_stream(seed, r). Continuous phase: NLopt's Subplex
 * (LN_SBPLX, derivative free: the objective has kinks where a cap starts to bind) over the
 * drives of the on LEDs in [0, 1] and the time weights in [0.05, 1], from the best plan.
 * Deterministic: every tie goes to the first candidate in a fixed order.
 *
 * The patterns must light the pearl from three independent directions when the problem asks
 * (plan_problem.min_direction_share > 0, plan_directions.h): every phase minimises the bound
 * plus an exact penalty on the direction share's shortfall, and the plan returned has the
 * share to within 10⁻³. */
#ifndef PEARLRIG_PLAN_SEARCH_H
#define PEARLRIG_PLAN_SEARCH_H

#include <stdbool.h>
#include <stdint.h>

#include "plan_fisher.h"

struct plan_search_options {
	int max_patterns;        /* K, 1..PLAN_MAX_PATTERNS */
	double budget_us;        /* Σ (exposure + settle) */
	double min_exposure_us;  /* the camera's shortest exposure */
	double max_exposure_us;  /* and longest */
	uint64_t seed;
	int restarts;            /* random starts after the greedy one */
	int max_steps;           /* moves per local search */
	int continuous_evals;    /* NLopt evaluations; 0 skips the continuous phase */
	/* progress (stderr in the program); may be NULL */
	void (*progress)(void *user, const char *stage, int step, double objective);
	void *user;
};

void plan_search_options_default(struct plan_search_options *o);

/* The best objective after each evaluation, for the plot. */
struct plan_search_trace {
	int count, cap;
	double *objective;       /* best so far after evaluation i */
	unsigned char *stage;    /* 0 greedy, 1 restarts, 2 continuous */
};

void plan_search_trace_free(struct plan_search_trace *t);

/* Exposures for a plan's drives by the rule above, with time weights u (NULL = all 1).
 * Returns 0, or -ERANGE when the budget cannot hold the patterns at the shortest exposure or
 * a pattern saturates even at the shortest exposure. */
int plan_allocate_exposures(const struct plan_problem *pb, const struct plan_search_options *o,
			    struct plan *plan, const double *u);

/* Search. best receives the plan, best_eval its evaluation; trace (may be NULL) the
 * history of the search's merit (the objective, plus the direction penalty while short).
 * Returns 0, -EINVAL (bad options; also a direction share asked of fewer than 3 patterns),
 * -ERANGE (no feasible plan), -ENOMEM. */
int plan_search(const struct plan_problem *pb, const struct plan_search_options *o,
		struct plan *best, struct plan_eval *best_eval, struct plan_search_trace *trace);

#endif
