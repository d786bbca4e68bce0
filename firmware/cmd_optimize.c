/* pearlrig optimize: choose the lighting by simulation (issue 7). Renders a synthetic
 * population's basis images once (core/light_basis), scores plans by the Cramér–Rao bound of
 * the graded parameters (core/plan_fisher), searches (core/plan_search), and writes a plan
 * file the rig config can include, a contact sheet and the search's objective plot.
 *
 * With -DPEARLRIG_MPI (make MPI=1) the population is split across MPI ranks: each renders its
 * pearls (i % ranks == rank), every rank then receives every pearl's reduced data (broadcast
 * from its owner in pearl order), and each plan evaluation sums the per-pearl Fisher matrices
 * with MPI_Allreduce — one contributor per slot, so the sum is exact and the plan is the one
 * process's, bit for bit. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#ifdef PEARLRIG_MPI
#include <mpi.h>
#endif

#include "cli.h"
#include "commands.h"
#include "evaluation.h"
#include "grade_table.h"
#include "grader.h"
#include "image.h"
#include "light_basis.h"
#include "pearl_fit.h"
#include "plan_fisher.h"
#include "plan_search.h"
#include "rig_config.h"
#include "sensor_model.h"
#include "sim_world.h"
#include "station.h"

#define CMD "optimize"
#define ARAGONITE_FD_NM 5.0
#define MAX_CANDIDATE_RINGS 8
/* the least direction share (core/plan_directions.h) by default. Measured with evaluate on
 * config/sim.ini (40 pearls, seed 2002; docs/model.md, "Three directions"): plans at 0 and
 * 0.25 graded the surface wrong (half and 60 % right), the shipped plan (0.39) and the
 * optimised one at 0.49 right; 0.35 lies between and admits the shipped plan. */
#define DEFAULT_DIRECTION_SHARE 0.35

/* Pearls graded under the new plan to measure the grader's grain κ (about 60 % of the sim's
 * population fit with grain enough to tell, κ's per-pearl sd ≈ 0.3: its rms to ≈ ±0.07), and
 * the fewest such pearls a κ is written from. */
#define DEFAULT_CALIBRATION_PEARLS 32
#define CALIBRATION_MIN_KAPPA_PEARLS 5

static const char optimize_usage[] =
	"Usage: pearlrig optimize --rig FILE --out PLAN.ini [--population N] [--patterns K]\n"
	"                         [--budget-ms T] [--seed S] [--candidates ring:EL:AZSTEP,...]\n"
	"                         [--downsample N] [--restarts N] [--evals N] [--exact-check N]\n"
	"                         [--saturation LEVEL] [--highlight-share F] [--grades FILE]\n"
	"                         [--min-direction-share S] [--calibrate N]\n"
	"\n"
	"Chooses the rig's lighting by simulation: renders one image per LED (and its\n"
	"derivatives) for N synthetic pearls of the rig's population, then searches which LEDs\n"
	"are on in each of 1..K patterns, their powers and the exposures, for the smallest\n"
	"Cramer-Rao bound on the graded parameters (ln roughness: luster; blemish density:\n"
	"surface) in units of their class widths, the nuisance parameters marginalised, within\n"
	"the capture-time budget, without saturating the population's brightest pearl, and\n"
	"with the patterns lighting the pearl from three independent directions (the grader\n"
	"estimates the grain's tilt per pixel from them).\n"
	"Writes PLAN.ini ([pattern opt-N] sections and a [plan] steps line: include it from the\n"
	"rig's [plan] with include = PLAN.ini), PLAN.sheet.png (a reference pearl under each\n"
	"pattern: the rig's plan on top, the optimised one below), PLAN.objective.dat and\n"
	"PLAN.objective.png (the objective over the search). Prints the report on stdout:\n"
	"objective, bounds and expected grade accuracy before (the rig's plan) and after, and\n"
	"the chosen LEDs, powers and exposures, and the grader's grain kappa under the plan\n"
	"(measured by grading --calibrate pearls through the simulated rig; written with the\n"
	"plan). Progress on stderr.\n"
	"\n"
	"  --rig FILE          the rig configuration (its geometry, camera, population, plan)\n"
	"  --out PLAN.ini      the plan file to write\n"
	"  --population N      synthetic pearls (default 50), drawn with --seed\n"
	"  --patterns K        at most K front-lit patterns (default 4; 1..16)\n"
	"  --budget-ms T       capture time: exposures + settle, silhouette steps included\n"
	"                      (default: the rig plan's)\n"
	"  --seed S            population and search seed (default 1)\n"
	"  --candidates LIST   extra LEDs for a new rig: ring:EL_DEG:AZ_STEP_DEG (EL from the\n"
	"                      camera axis, 90 = grazing), comma separated\n"
	"  --downsample N      basis images at 1/N of the frame's resolution (default 2)\n"
	"  --restarts N        random restarts of the local search (default 3)\n"
	"  --evals N           NLopt evaluations for powers and exposures (default 400; 0 = none)\n"
	"  --exact-check N     per-pixel check of the bound on the first N pearls (default 4)\n"
	"  --saturation LEVEL  highest frame value allowed (default 0.9 of full scale)\n"
	"  --highlight-share F each LED's brightest share F of a pearl's pixels (the specular\n"
	"                      highlight's core) may clip and is given no information; every\n"
	"                      other pixel stays below LEVEL (default 0.02; 0 = no pixel clips)\n"
	"  --grades FILE       grade table (default: the rig's [grading] table, else grades.ini\n"
	"                      beside the rig file)\n"
	"  --min-direction-share S  the least share of the lighting's information in its\n"
	"                      weakest direction, 3 lambda_min(M) / tr(M) with M the patterns'\n"
	"                      irradiance vectors' exposure-weighted scatter: 0 for one LED mix\n"
	"                      repeated, 0.75 for each LED of a 45-degree ring alone (default\n"
	"                      0.35; 0 = no constraint; above 0 needs K >= 3)\n"
	"  --calibrate N       grade N pearls of the population drawn with seed S + 1 under\n"
	"                      the plan through the simulated rig and write the grain kappa\n"
	"                      their truth implies as the plan's [plan] grain_kappa and\n"
	"                      grain_kappa_sd (default 32; 0 = none; needs the sim drivers)\n"
	"Exit: 0 done, 1 no feasible plan or a file could not be written, 2 bad options/config,\n"
	"4 internal error.\n";

struct ring {
	double el_deg, az_step_deg;
};

struct opt_args {
	const char *rig_path, *out_path, *grades_path;
	int population, patterns, downsample, restarts, evals, exact_check, calibrate;
	double budget_ms, saturation, highlight_share, min_direction_share;
	uint64_t seed;
	int ring_count;
	struct ring rings[MAX_CANDIDATE_RINGS];
};

/* One LED the optimiser may switch: a rig channel, or a candidate position (channel -1). */
struct led_info {
	int channel;
	struct render_light light;
	double el_deg, az_deg;
};

struct ctx {
	struct opt_args a;
	struct rig_config *cfg;
	struct grade_table table;
	struct sim_world *world;
	int rank, ranks;
	int led_count;
	struct led_info leds[PLAN_MAX_LEDS];
	double enclosure[PLAN_MAX_LEDS][3];
	struct pearl_fit_rig fit_rig;
	int fit_step[PEARL_FIT_MAX_PATTERNS];
	double resp_per_us;
	struct plan before;
	double silhouette_us;     /* the rig's silhouette steps, kept as they are */
	struct plan_pearl *pearls;
	struct plan_problem pb;
	double t0;
};

static double now_s(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* ---- MPI ------------------------------------------------------------------------------------ */

#ifdef PEARLRIG_MPI
static void mpi_reduce(double *buf, size_t n, void *user)
{
	(void)user;
	while (n > 0) {
		int chunk = n > (size_t)1 << 28 ? 1 << 28 : (int)n;

		MPI_Allreduce(MPI_IN_PLACE, buf, chunk, MPI_DOUBLE, MPI_SUM, MPI_COMM_WORLD);
		buf += chunk;
		n -= (size_t)chunk;
	}
}
#endif

/* Whether every rank succeeded (a logical AND across ranks). */
static int all_ok(struct ctx *c, int ok)
{
#ifdef PEARLRIG_MPI
	if (c->ranks > 1)
		MPI_Allreduce(MPI_IN_PLACE, &ok, 1, MPI_INT, MPI_LAND, MPI_COMM_WORLD);
#else
	(void)c;
#endif
	return ok;
}

/* Every rank receives every pearl: the owner of pearl i (i % ranks) broadcasts it. */
static int share_pearls(struct ctx *c)
{
#ifdef PEARLRIG_MPI
	for (int i = 0; i < c->a.population && c->ranks > 1; i++) {
		int owner = i % c->ranks, ret = 0;
		unsigned long long size = 0;
		void *buf;

		if (owner == c->rank)
			size = plan_pearl_pack_size(&c->pearls[i]);
		MPI_Bcast(&size, 1, MPI_UNSIGNED_LONG_LONG, owner, MPI_COMM_WORLD);
		buf = malloc(size ? size : 1);
		if (!buf)
			return -ENOMEM;
		if (owner == c->rank)
			plan_pearl_pack(&c->pearls[i], buf);
		MPI_Bcast(buf, (int)size, MPI_BYTE, owner, MPI_COMM_WORLD);
		if (owner != c->rank)
			ret = plan_pearl_unpack(buf, size, &c->pearls[i]);
		free(buf);
		if (!all_ok(c, !ret))
			return ret ? ret : -EIO;
	}
#else
	(void)c;
#endif
	return 0;
}

/* ---- options -------------------------------------------------------------------------------- */

static int parse_candidates(const char *text, struct opt_args *a)
{
	char buf[512], *save = NULL;

	if (strlen(text) >= sizeof(buf))
		goto bad;
	strcpy(buf, text);
	for (char *item = strtok_r(buf, ",", &save); item; item = strtok_r(NULL, ",", &save)) {
		struct ring *r;
		char *end;

		if (a->ring_count == MAX_CANDIDATE_RINGS) {
			cli_error(CMD, "--candidates: at most %d rings", MAX_CANDIDATE_RINGS);
			return -EINVAL;
		}
		r = &a->rings[a->ring_count];
		if (strncmp(item, "ring:", 5))
			goto bad;
		r->el_deg = strtod(item + 5, &end);
		if (end == item + 5 || *end != ':')
			goto bad;
		item = end + 1;
		r->az_step_deg = strtod(item, &end);
		if (end == item || *end)
			goto bad;
		if (!(r->el_deg > 0 && r->el_deg <= 90) ||
		    !(r->az_step_deg >= 1 && r->az_step_deg <= 360))
			goto bad;
		a->ring_count++;
	}
	if (a->ring_count)
		return 0;
bad:
	cli_error(CMD, "--candidates '%s' is not ring:EL_DEG:AZ_STEP_DEG,... (EL in (0, 90], step "
		  "in [1, 360])", text);
	return -EINVAL;
}

static int parse_args(int argc, char **argv, struct opt_args *a)
{
	enum { O_RIG = 256, O_OUT, O_POP, O_PAT, O_BUDGET, O_SEED, O_CAND, O_DS, O_RESTARTS,
	       O_EVALS, O_EXACT, O_SAT, O_GRADES, O_HL, O_DIRS, O_CAL };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "out", required_argument, NULL, O_OUT },
		{ "population", required_argument, NULL, O_POP },
		{ "patterns", required_argument, NULL, O_PAT },
		{ "budget-ms", required_argument, NULL, O_BUDGET },
		{ "seed", required_argument, NULL, O_SEED },
		{ "candidates", required_argument, NULL, O_CAND },
		{ "downsample", required_argument, NULL, O_DS },
		{ "restarts", required_argument, NULL, O_RESTARTS },
		{ "evals", required_argument, NULL, O_EVALS },
		{ "exact-check", required_argument, NULL, O_EXACT },
		{ "saturation", required_argument, NULL, O_SAT },
		{ "grades", required_argument, NULL, O_GRADES },
		{ "highlight-share", required_argument, NULL, O_HL },
		{ "min-direction-share", required_argument, NULL, O_DIRS },
		{ "calibrate", required_argument, NULL, O_CAL },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	int c;

	memset(a, 0, sizeof(*a));
	a->population = 50;
	a->patterns = 4;
	a->downsample = 2;
	a->restarts = 3;
	a->evals = 400;
	a->exact_check = 4;
	a->calibrate = DEFAULT_CALIBRATION_PEARLS;
	a->budget_ms = -1;
	a->saturation = 0.9;
	a->highlight_share = 0.02;
	a->min_direction_share = DEFAULT_DIRECTION_SHARE;
	a->seed = 1;
	optind = 1;
	while ((c = cli_getopt(CMD, argc, argv, ":h", longopts)) != -1) {
		int bad = 0;

		switch (c) {
		case 'h':
			fputs(optimize_usage, stdout);
#ifdef PEARLRIG_MPI
			fputs("\nThis is the MPI build: run it under mpirun -np N; the population is split "
			      "across the ranks\nand the plan is the one process's.\n", stdout);
#endif
			return 1;
		case O_RIG:
			a->rig_path = optarg;
			break;
		case O_OUT:
			a->out_path = optarg;
			break;
		case O_GRADES:
			a->grades_path = optarg;
			break;
		case O_POP:
			bad = cli_parse_int(CMD, "--population", optarg, 1, 100000, &a->population);
			break;
		case O_PAT:
			bad = cli_parse_int(CMD, "--patterns", optarg, 1, PLAN_MAX_PATTERNS,
					    &a->patterns);
			break;
		case O_BUDGET:
			bad = cli_parse_double(CMD, "--budget-ms", optarg, 0.001, 1e5, &a->budget_ms);
			break;
		case O_SEED:
			bad = cli_parse_u64(CMD, "--seed", optarg, &a->seed);
			break;
		case O_CAND:
			bad = parse_candidates(optarg, a);
			break;
		case O_DS:
			bad = cli_parse_int(CMD, "--downsample", optarg, 1, 16, &a->downsample);
			break;
		case O_RESTARTS:
			bad = cli_parse_int(CMD, "--restarts", optarg, 0, 1000, &a->restarts);
			break;
		case O_EVALS:
			bad = cli_parse_int(CMD, "--evals", optarg, 0, 1000000, &a->evals);
			break;
		case O_EXACT:
			bad = cli_parse_int(CMD, "--exact-check", optarg, 0, 100000, &a->exact_check);
			break;
		case O_HL:
			bad = cli_parse_double(CMD, "--highlight-share", optarg, 0, 0.5,
					       &a->highlight_share);
			break;
		case O_SAT:
			bad = cli_parse_double(CMD, "--saturation", optarg, 0.01, 1, &a->saturation);
			break;
		case O_DIRS:
			bad = cli_parse_double(CMD, "--min-direction-share", optarg, 0, 1,
					       &a->min_direction_share);
			break;
		case O_CAL:
			bad = cli_parse_int(CMD, "--calibrate", optarg, 0, 100000, &a->calibrate);
			break;
		default:
			return -EINVAL;
		}
		if (bad)
			return -EINVAL;
	}
	if (cli_reject_positional(CMD, argc, argv))
		return -EINVAL;
	if (a->min_direction_share > 0 && a->patterns < 3) {
		cli_error(CMD, "--patterns %d: patterns from three independent directions need "
			  "K >= 3 (or --min-direction-share 0)", a->patterns);
		return -EINVAL;
	}
	if (!a->rig_path || !a->out_path) {
		cli_error(CMD, "%s is required (see --help)", a->rig_path ? "--out PLAN.ini" :
									  "--rig FILE");
		return -EINVAL;
	}
	if (a->exact_check > a->population)
		a->exact_check = a->population;
	return 0;
}

/* ---- the rig as the optimiser models it ------------------------------------------------------- */

static void dir_of(const char *path, char *dir, size_t len)
{
	const char *slash = strrchr(path, '/');

	if (!slash)
		snprintf(dir, len, ".");
	else
		snprintf(dir, len, "%.*s", (int)(slash - path), path);
}

static int load_grades(struct ctx *c)
{
	char path[RIG_PATH_LEN + 64], dir[RIG_PATH_LEN], err[1024];
	int ret;

	if (c->a.grades_path) {
		snprintf(path, sizeof(path), "%s", c->a.grades_path);
	} else if (c->cfg->grading.table_path[0]) {
		snprintf(path, sizeof(path), "%s", c->cfg->grading.table_path);
	} else {
		dir_of(c->cfg->path, dir, sizeof(dir));
		snprintf(path, sizeof(path), "%s/%s", dir, GRADER_TABLE_FILE);
	}
	ret = grade_table_load(path, &c->table, err, sizeof(err));
	if (ret) {
		cli_error(CMD, "grade table %s", err);
		return ret;
	}
	if (c->table.luster_count < 2 || c->table.surface_count < 2) {
		cli_error(CMD, "grade table %s: luster and surface need two classes at least", path);
		return -EINVAL;
	}
	return 0;
}

/* The class width of a graded parameter: the mean width of the table's finite classes (the
 * first class from 0 for the surface; luster in ln m between bounds). */
static double class_scale(const struct grade_class *cls, int count, bool log_scale)
{
	double sum = 0;
	int n = 0;

	for (int i = 0; i + 1 < count; i++) {
		double lo = i ? cls[i - 1].bound : (log_scale ? NAN : 0), hi = cls[i].bound;

		if (log_scale && i == 0)
			continue; /* the best luster class reaches m → 0: no width */
		if (!isfinite(hi))
			continue;
		sum += log_scale ? log(hi / lo) : hi - lo;
		n++;
	}
	return n ? sum / n : 1.0;
}

static int setup_leds(struct ctx *c)
{
	const struct sim_geometry *g = &c->cfg->geometry;
	int led_channel[PEARL_FIT_MAX_LEDS];
	char err[1024];
	double all = 0, dist = 0;
	int ret;

	ret = grader_fit_rig_from_config(c->cfg, GRADER_SOURCE_SENSOR, &c->fit_rig, c->fit_step,
					 led_channel, err, sizeof(err));
	if (ret) {
		cli_error(CMD, "%s", err);
		return ret;
	}
	/* the sim camera's enclosure: its radiance at full drive of every LED, shared by the
	 * LEDs' irradiance at the seat */
	for (int ch = 0; ch < g->led_count; ch++) {
		const double *p = g->leds[ch].position_mm;
		double d2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];

		if (sim_geometry_is_led(g, ch))
			all += g->leds[ch].power / (d2 > 1 ? d2 : 1);
	}
	for (int j = 0; j < c->fit_rig.led_count; j++) {
		struct led_info *li = &c->leds[c->led_count++];
		const double *p = c->fit_rig.leds[j].position_mm;
		double d = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);

		li->channel = led_channel[j];
		li->light = c->fit_rig.leds[j];
		li->el_deg = acos(p[2] / d) * 180 / M_PI;
		li->az_deg = fmod(atan2(p[1], p[0]) * 180 / M_PI + 360, 360);
		dist += d / c->fit_rig.led_count;
	}
	for (int r = 0; r < c->a.ring_count; r++) {
		const struct ring *ring = &c->a.rings[r];

		for (double az = 0; az < 360 - 1e-9; az += ring->az_step_deg) {
			struct led_info *li;
			double el = ring->el_deg * M_PI / 180, a = az * M_PI / 180;

			/* candidates become channels after the rig's own */
			if (c->led_count == PLAN_MAX_LEDS ||
			    c->cfg->lights.channel_count + (c->led_count + 1 - c->fit_rig.led_count) >
				    HAL_MAX_CHANNELS) {
				cli_error(CMD, "--candidates: more than %d light channels in all",
					  HAL_MAX_CHANNELS);
				return -EINVAL;
			}
			li = &c->leds[c->led_count++];
			li->channel = -1;
			li->light = c->fit_rig.leds[0];
			li->light.position_mm[0] = dist * sin(el) * cos(a);
			li->light.position_mm[1] = dist * sin(el) * sin(a);
			li->light.position_mm[2] = dist * cos(el);
			li->el_deg = ring->el_deg;
			li->az_deg = az;
		}
	}
	for (int l = 0; l < c->led_count; l++) {
		const double *p = c->leds[l].light.position_mm;
		double d2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
		double share = all > 0 ? c->leds[l].light.power / (d2 > 1 ? d2 : 1) / all : 0;

		for (int k = 0; k < 3; k++)
			c->enclosure[l][k] = g->enclosure_rgb[k] * share;
		/* the LED's irradiance vector at the seat: power / r² toward the LED */
		for (int k = 0; k < 3; k++)
			c->pb.irradiance[l][k] =
				d2 > 0 ? c->leds[l].light.power / d2 * p[k] / sqrt(d2) : 0;
	}
	return 0;
}

static int setup_sensor(struct ctx *c)
{
	const struct rig_config *cfg = c->cfg;
	struct plan_sensor *s = &c->pb.sensor;
	double ng, nf0, nf1;

	c->resp_per_us = cfg->grading.responsivity_per_us > 0 ?
				 cfg->grading.responsivity_per_us :
			 !strcmp(cfg->camera.driver, "sim") ?
				 SENSOR_E_PER_RADIANCE_US /
					 (cfg->camera.full_well_e > 0 ? cfg->camera.full_well_e :
									10000.0) :
				 0;
	if (!(c->resp_per_us > 0)) {
		cli_error(CMD, "%s: [grading] responsivity_per_us is needed for a %s camera",
			  cfg->path, cfg->camera.driver);
		return -EINVAL;
	}
	/* the grader's noise model (grader.h) at unity gain: var = ng v + nf(exposure) */
	grader_noise_model(&cfg->camera, 1.0, 0.0, GRADER_SOURCE_SENSOR, &ng, &nf0);
	grader_noise_model(&cfg->camera, 1.0, 1e6, GRADER_SOURCE_SENSOR, &ng, &nf1);
	s->frame_per_radiance_us = c->resp_per_us;
	s->noise_gain = ng;
	s->read_var = nf0;
	s->dark_var_per_us = (nf1 - nf0) / 1e6;
	s->saturation_level = c->a.saturation;
	s->clip_level = 1.0;
	return 0;
}

/* The rig's current plan in the optimiser's terms: its front-lit steps; silhouette steps are
 * kept as they are and their time is taken off the budget. */
static void setup_before(struct ctx *c)
{
	const struct rig_config *cfg = c->cfg;

	memset(&c->before, 0, sizeof(c->before));
	c->before.pattern_count = c->fit_rig.pattern_count;
	for (int k = 0; k < c->fit_rig.pattern_count; k++) {
		for (int j = 0; j < c->fit_rig.led_count; j++)
			c->before.drive[k][j] = c->fit_rig.drive[k][j];
		/* exposure × gain: the frame value per radiance, which is what the bound sees */
		c->before.exposure_us[k] = c->fit_rig.frame_per_radiance[k] / c->resp_per_us;
	}
	c->silhouette_us = 0;
	for (int s = 0; s < cfg->step_count; s++)
		if (rig_config_pattern_is_silhouette(cfg, cfg->steps[s].pattern))
			c->silhouette_us += cfg->steps[s].exposure_us + cfg->settle_ms * 1000.0;
}

/* The population's spread of each parameter: the Gaussian prior of the Bayesian bound. A
 * uniform draw over [lo, hi] has σ = (hi − lo)/√12. */
static void setup_prior(struct ctx *c)
{
	const struct sim_population *pop = &c->cfg->population;
	double *s = c->pb.prior_sigma;

	/* luster l ~ U(0, 1), m = 0.35 (1/7)^l: ln m uniform over ln 7 (render_controls.c) */
	s[PLAN_LN_ROUGHNESS] = log(7.0) / sqrt(12.0);
	s[PLAN_BLEMISH_DENSITY] = pop->blemish_density_max_per_mm2 > 0 ?
					  pop->blemish_density_max_per_mm2 / sqrt(12.0) :
					  0.01;
	/* body albedos 0.1..0.9 over the families (sim/feeder_sim.c) */
	s[PLAN_ALBEDO_R] = s[PLAN_ALBEDO_G] = s[PLAN_ALBEDO_B] = 0.8 / sqrt(12.0);
	/* depth d ~ U(0, 1): interference strength 0.1 + 0.9 d */
	s[PLAN_INTERFERENCE_STRENGTH] = 0.9 / sqrt(12.0);
	s[PLAN_ARAGONITE_NM] = fmax(pop->aragonite_nm_max - pop->aragonite_nm_min, 20.0) /
			       sqrt(12.0);
	/* luster l ~ U(0, 1): blur strength 0.3 − 0.15 l, growth 1.2 − 0.9 l */
	s[PLAN_BLUR_STRENGTH] = 0.15 / sqrt(12.0);
	s[PLAN_BLUR_GROWTH] = 0.9 / sqrt(12.0);
}

/* ---- the basis of the population ---------------------------------------------------------- */

static int pearl_tables(struct ctx *c, const struct nacre *n, double delta_nm,
			const struct nacre_tables **t)
{
	struct nacre m = *n;
	char err[512];
	int ret;

	m.aragonite_nm += delta_nm;
	ret = sim_world_tables(c->world, &m, t, err, sizeof(err));
	if (ret)
		cli_error(CMD, "%s", err);
	return ret;
}

static int basis_scene(struct ctx *c, int index, struct light_basis_scene *s,
		       struct sim_pearl_truth *truth)
{
	struct render_scene sc;
	const struct nacre_tables *t0, *tm, *tp;
	int ret;

	sim_population_draw(&c->cfg->population, c->a.seed, (uint64_t)index, truth);
	ret = pearl_tables(c, &truth->nacre, 0, &t0);
	if (!ret)
		ret = pearl_tables(c, &truth->nacre, -ARAGONITE_FD_NM, &tm);
	if (!ret)
		ret = pearl_tables(c, &truth->nacre, ARAGONITE_FD_NM, &tp);
	if (ret)
		return ret;
	sim_pearl_scene(truth, &sc);
	memset(s, 0, sizeof(*s));
	s->pearl = sc.pearl;
	s->pearl.tables = t0;
	s->blur = sc.blur;
	s->tables_thin = tm;
	s->tables_thick = tp;
	s->aragonite_step_nm = ARAGONITE_FD_NM;
	s->camera = c->fit_rig.camera;
	s->led_count = c->led_count;
	for (int l = 0; l < c->led_count; l++) {
		s->leds[l] = c->leds[l].light;
		memcpy(s->enclosure_rgb[l], c->enclosure[l], sizeof(s->enclosure_rgb[l]));
	}
	return 0;
}

static int compute_basis(struct ctx *c)
{
	int n = c->a.population, done = 0, mine = 0, ret = 0;

	for (int i = c->rank; i < n; i += c->ranks)
		mine++;
	for (int i = c->rank; i < n; i += c->ranks) {
		struct light_basis_scene s;
		struct light_basis_options o;
		struct sim_pearl_truth t;

		ret = basis_scene(c, i, &s, &t);
		if (ret)
			break;
		light_basis_options_default(&o);
		o.downsample = c->a.downsample;
		o.keep_images = i < c->a.exact_check;
		o.highlight_share = c->a.highlight_share;
		o.exact_count = 1;
		o.exact_plans = &c->before;
		o.sensor = &c->pb.sensor;
		ret = light_basis_compute(&s, &o, &c->pearls[i]);
		if (ret) {
			cli_error(CMD, "pearl %d: cannot render its basis: %s", i, strerror(-ret));
			break;
		}
		done++;
		if (c->rank == 0 && (done == mine || done % 5 == 0))
			fprintf(stderr, "optimize: basis %d/%d pearls%s (%.1f s)\n",
				done == mine ? n : done * c->ranks, n,
				c->ranks > 1 ? " (about, all ranks)" : "", now_s() - c->t0);
	}
	if (!all_ok(c, !ret))
		return ret ? ret : -EIO;
	return share_pearls(c);
}

/* ---- reporting --------------------------------------------------------------------------------- */

static void progress(void *user, const char *stage, int step, double objective)
{
	struct ctx *c = user;

	if (c->rank == 0)
		fprintf(stderr, "optimize: %s %d: objective %.6g (%.1f s)\n", stage, step, objective,
			now_s() - c->t0);
}

/* Mean expected grade accuracy: grade_confidence of each pearl's truth at its bounds. */
static double expected_accuracy(struct ctx *c, const double *sigma, int count)
{
	double sum = 0;

	for (int i = 0; i < count; i++) {
		struct sim_pearl_truth t;
		struct grade_inputs in;

		sim_population_draw(&c->cfg->population, c->a.seed, (uint64_t)i, &t);
		memset(&in, 0, sizeof(in));
		in.diameter_mm = t.pearl.diameter_mm;
		in.shape = grader_pearl_shape(&t.pearl);
		for (int k = 0; k < 3; k++)
			in.albedo_rgb[k] = t.pearl.body_rgb[k] * t.pearl.diffuse_strength;
		in.roughness_m = t.pearl.roughness_m;
		in.blemish_density_per_mm2 = t.pearl.blemish_density_per_mm2;
		sum += grade_confidence(&c->table, &in, sigma[2 * i], sigma[2 * i + 1]);
	}
	return sum / count;
}

struct summary {
	struct plan_eval approx, exact;    /* all pearls: approximated; exact (before only) */
	double accuracy_approx, accuracy_exact;
	bool have_exact;
	double peak_level;                 /* the brightest frame value that may not clip */
	/* the exact-check subset */
	double check_approx, check_exact;
};

/* What the calibration measured: κ over its pearls, how many it graded, why none was. */
struct calibration {
	bool measured;                /* kappa holds enough pearls to write */
	struct evaluation_kappa kappa;
	int pearls, graded;
	uint64_t seed;
	char note[256];               /* why κ was not measured, "" when it was */
};

static int summarise(struct ctx *c, const struct plan *pl, bool before, struct summary *s)
{
	int n = c->a.population;
	double *sig = malloc((size_t)n * PLAN_GRADED * sizeof(double));
	int ret;

	if (!sig)
		return -ENOMEM;
	memset(s, 0, sizeof(*s));
	ret = plan_evaluate(&c->pb, pl, 1, &s->approx, sig);
	s->peak_level = plan_peak_level(&c->pb, pl);
	if (!ret)
		s->accuracy_approx = expected_accuracy(c, sig, n);
	if (!ret && before) {
		double *F = malloc((size_t)n * PLAN_PARAM_COUNT * PLAN_PARAM_COUNT * sizeof(double));

		if (!F) {
			free(sig);
			return -ENOMEM;
		}
		for (int i = 0; i < n; i++)
			memcpy(F + (size_t)i * PLAN_PARAM_COUNT * PLAN_PARAM_COUNT,
			       c->pearls[i].exact_fisher,
			       PLAN_PARAM_COUNT * PLAN_PARAM_COUNT * sizeof(double));
		plan_evaluate_fisher(&c->pb, F, &s->exact, sig);
		s->exact.capture_us = s->approx.capture_us;
		s->accuracy_exact = expected_accuracy(c, sig, n);
		s->have_exact = true;
		free(F);
	}
	if (!ret && c->a.exact_check > 0) {
		struct plan_problem sub = c->pb;
		struct plan_eval e;

		sub.pearl_count = c->a.exact_check;
		sub.reduce = c->pb.reduce;
		ret = plan_evaluate(&sub, pl, 1, &e, NULL);
		s->check_approx = e.objective;
		sub.exact = true;
		if (!ret)
			ret = plan_evaluate(&sub, pl, 1, &e, NULL);
		s->check_exact = e.objective;
	}
	free(sig);
	return ret;
}

static void led_label(const struct ctx *c, int l, char *buf, size_t len)
{
	const struct led_info *li = &c->leds[l];

	if (li->channel >= 0)
		snprintf(buf, len, "ch%d (el %.0f az %.0f)", li->channel, li->el_deg, li->az_deg);
	else
		snprintf(buf, len, "cand%d (el %.0f az %.0f)", l, li->el_deg, li->az_deg);
}

static void print_plan(const struct ctx *c, const char *title, const struct plan *pl,
		       const char *const *names)
{
	printf("%s:\n", title);
	for (int k = 0; k < pl->pattern_count; k++) {
		printf("  %-12s exposure %8.1f us  ", names[k], pl->exposure_us[k]);
		for (int l = 0; l < c->led_count; l++) {
			char lab[64];

			if (!(pl->drive[k][l] > 0))
				continue;
			led_label(c, l, lab, sizeof(lab));
			printf(" %s:%.3f", lab, pl->drive[k][l]);
		}
		printf("\n");
	}
}

static void print_report(const struct ctx *c, const struct summary *b, const struct summary *a,
			 const struct plan *after, const char *const *after_names, int evals,
			 double search_s)
{
	const char *before_names[PLAN_MAX_PATTERNS];
	char lab[64];

	for (int k = 0; k < c->before.pattern_count; k++)
		before_names[k] = c->cfg->patterns[c->cfg->steps[c->fit_step[k]].pattern].name;
	printf("pearlrig optimize: %s, %d pearls (seed %llu), %d LEDs (%d candidates), "
	       "budget %.3f ms (%.3f ms of silhouette steps)\n",
	       c->cfg->path, c->a.population, (unsigned long long)c->a.seed, c->led_count,
	       c->led_count - c->fit_rig.led_count, c->a.budget_ms,
	       c->silhouette_us / 1000);
	printf("objective = mean over pearls of sigma(ln m)/%.4g + sigma(density)/%.4g "
	       "(class widths)\n", c->pb.graded_scale[0], c->pb.graded_scale[1]);
	printf("%-34s %16s %16s\n", "", "before", "after");
	printf("%-34s %16.6g %16.6g\n", "objective (search's bound)", b->approx.objective,
	       a->approx.objective);
	printf("%-34s %16.6g %16s\n", "objective (exact, clipped pixels)", b->exact.objective,
	       "-");
	printf("%-34s %16.6g %16.6g\n", "sigma ln_roughness (mean)", b->approx.sigma_mean[0],
	       a->approx.sigma_mean[0]);
	printf("%-34s %16.6g %16s\n", "sigma ln_roughness (exact)", b->exact.sigma_mean[0], "-");
	printf("%-34s %16.6g %16.6g\n", "sigma blemish_density (mean)", b->approx.sigma_mean[1],
	       a->approx.sigma_mean[1]);
	printf("%-34s %16.6g %16s\n", "sigma blemish_density (exact)", b->exact.sigma_mean[1],
	       "-");
	printf("%-34s %16.4f %16.4f\n", "expected grade accuracy", b->accuracy_approx,
	       a->accuracy_approx);
	printf("%-34s %16.4f %16s\n", "expected grade accuracy (exact)", b->accuracy_exact, "-");
	printf("%-34s %16.3f %16.3f\n", "front-lit capture ms", b->approx.capture_us / 1000,
	       a->approx.capture_us / 1000);
	printf("%-34s %16.3f %16.3f\n", "brightest frame value", b->peak_level, a->peak_level);
	snprintf(lab, sizeof(lab), "direction share (at least %.3g)", c->pb.min_direction_share);
	printf("%-34s %16.3f %16.3f\n", lab, b->approx.direction_share, a->approx.direction_share);
	if (c->a.exact_check > 0)
		printf("%-34s %8.4g/%-7.4g %8.4g/%-7.4g\n", "exact check (first pearls) ap/ex",
		       b->check_approx, b->check_exact, a->check_approx, a->check_exact);
	printf("search: %d plan evaluations in %.2f s\n", evals, search_s);
	print_plan(c, "before (the rig's plan)", &c->before, before_names);
	print_plan(c, "after", after, after_names);
}

/* ---- the plan file --------------------------------------------------------------------------- */

/* libinih's INI_MAX_LINE (200) less the line end: the longest line a rig config may hold */
#define PLAN_LINE_MAX 198

static int channel_count(const struct ctx *c)
{
	int extra = 0;

	for (int l = 0; l < c->led_count; l++)
		extra += c->leds[l].channel < 0;
	return c->cfg->lights.channel_count + extra;
}

/* "power = P, P, ..." of pattern k over the rig's channels, candidates after them. */
static int format_power(const struct ctx *c, const struct plan *pl, int k, char *buf, size_t len)
{
	double power[HAL_MAX_CHANNELS] = { 0 };
	int n = snprintf(buf, len, "power = ");

	for (int l = 0, ch = c->cfg->lights.channel_count; l < c->led_count; l++)
		power[c->leds[l].channel >= 0 ? c->leds[l].channel : ch++] = pl->drive[k][l];
	for (int ch = 0; ch < channel_count(c) && n < (int)len; ch++)
		n += snprintf(buf + n, len - (size_t)n, "%s%.4g", ch ? ", " : "", power[ch]);
	return n;
}

/* "steps = NAME:US, ..." with the rig's silhouette steps after the front-lit ones. */
static int format_steps(const struct ctx *c, const struct plan *pl, char names[][RIG_NAME_LEN],
			char *buf, size_t len)
{
	const struct rig_config *cfg = c->cfg;
	int n = snprintf(buf, len, "steps = ");

	for (int k = 0; k < pl->pattern_count && n < (int)len; k++)
		n += snprintf(buf + n, len - (size_t)n, "%s%s:%.0f", k ? ", " : "", names[k],
			      pl->exposure_us[k]);
	for (int st = 0; st < cfg->step_count && n < (int)len; st++)
		if (rig_config_pattern_is_silhouette(cfg, cfg->steps[st].pattern))
			n += snprintf(buf + n, len - (size_t)n, ", %s:%.0f",
				      cfg->patterns[cfg->steps[st].pattern].name,
				      cfg->steps[st].exposure_us);
	return n;
}

/* Whether every line of the plan file fits a rig config's lines. */
static bool plan_fits(const struct ctx *c, const struct plan *pl, char names[][RIG_NAME_LEN])
{
	char line[2048];

	if (format_steps(c, pl, names, line, sizeof(line)) > PLAN_LINE_MAX)
		return false;
	for (int k = 0; k < pl->pattern_count; k++)
		if (format_power(c, pl, k, line, sizeof(line)) > PLAN_LINE_MAX)
			return false;
	return true;
}

static int write_plan(const struct ctx *c, const struct plan *pl, char names[][RIG_NAME_LEN],
		      const int *first, const struct summary *b, const struct summary *a,
		      const struct calibration *cal)
{
	const struct rig_config *cfg = c->cfg;
	char tmp[RIG_PATH_LEN + 16];
	FILE *f;
	int channels = cfg->lights.channel_count, extra = 0;

	for (int l = 0; l < c->led_count; l++)
		if (c->leds[l].channel < 0)
			extra++;
	snprintf(tmp, sizeof(tmp), "%s.tmp", c->a.out_path);
	f = fopen(tmp, "w");
	if (!f) {
		cli_error(CMD, "--out %s: %s", c->a.out_path, strerror(errno));
		return -errno;
	}
	/* every line within PLAN_LINE_MAX, the rig's path too */
	fprintf(f, "# Written by pearlrig optimize --population %d --patterns %d --budget-ms %g "
		   "--seed %llu\n# --rig %.*s\n", c->a.population, c->a.patterns, c->a.budget_ms,
		(unsigned long long)c->a.seed, PLAN_LINE_MAX - 8, cfg->path);
	fprintf(f, "# Include it from the rig's [plan] (include = THIS FILE); the rig's [plan] then "
		   "holds nothing but\n# include and settle_ms.\n");
	fprintf(f, "# objective (mean CRB sigma in class widths): rig plan %.6g, this plan %.6g\n",
		b->approx.objective, a->approx.objective);
	fprintf(f, "# expected grade accuracy: rig plan %.4f, this plan %.4f\n",
		b->accuracy_approx, a->accuracy_approx);
	fprintf(f, "# direction share (the weakest lighting direction's, at least %.3g): rig plan "
		   "%.3f, this plan %.3f\n", c->pb.min_direction_share, b->approx.direction_share,
		a->approx.direction_share);
	if (extra) {
		fprintf(f, "# This plan uses %d candidate LEDs: the rig needs [lights] channels = %d "
			   "and in [geometry]:\n", extra, channels + extra);
		for (int l = 0, ch = channels; l < c->led_count; l++)
			if (c->leds[l].channel < 0) {
				const double *p = c->leds[l].light.position_mm;

				fprintf(f, "#   led.%d = %.3f, %.3f, %.3f\n", ch++, p[0], p[1], p[2]);
			}
	}
	for (int k = 0; k < pl->pattern_count; k++) {
		char line[1024];

		if (first[k] != k)
			continue; /* the same pattern again */
		format_power(c, pl, k, line, sizeof(line));
		fprintf(f, "\n[pattern %s]\n%s\n", names[k], line);
	}
	{
		char line[1024];

		format_steps(c, pl, names, line, sizeof(line));
		fprintf(f, "\n[plan]\n%s\n", line);
	}
	if (rig_config_measures_silhouette(cfg))
		fprintf(f, "measure = %s\n",
			cfg->patterns[cfg->steps[cfg->measure_step].pattern].name);
	/* the grader's grain correction belongs to the plan (docs/model.md, the grain's tilt) */
	if (cal->measured) {
		fprintf(f, "# the grader's grain kappa under this plan, as pearlrig evaluate --count %d "
			   "--seed %llu\n# on a rig including it measures it ('grain kappa implied'; "
			   "%d pearls fitted with grain)\n", cal->pearls,
			(unsigned long long)cal->seed, cal->kappa.n);
		/* within what rig_config accepts */
		fprintf(f, "grain_kappa = %.3f\n", fmin(2, fmax(0.01, cal->kappa.rms)));
		if (isfinite(cal->kappa.sd))
			fprintf(f, "grain_kappa_sd = %.3f\n", fmin(2, fmax(0.001, cal->kappa.sd)));
	} else {
		fprintf(f, "# the grader's grain kappa under this plan is not measured (%s): run "
			   "pearlrig evaluate\n# on a rig that includes it and set grain_kappa (and "
			   "grain_kappa_sd) here to the\n# 'grain kappa implied' it prints\n",
			cal->note[0] ? cal->note : "--calibrate 0");
	}
	if (fclose(f) || rename(tmp, c->a.out_path)) {
		int e = errno;

		cli_error(CMD, "--out %s: %s", c->a.out_path, strerror(e));
		unlink(tmp);
		return -e;
	}
	return 0;
}

/* Rounded as written (powers to 4 decimals down, exposures to whole µs down): never brighter
 * than the plan the search found. */
static void round_plan(struct plan *pl, int L)
{
	for (int k = 0; k < pl->pattern_count; k++) {
		for (int l = 0; l < L; l++)
			pl->drive[k][l] = floor(pl->drive[k][l] * 1e4 + 1e-9) / 1e4;
		pl->exposure_us[k] = fmax(1.0, floor(pl->exposure_us[k]));
	}
}

/* Names for the plan's patterns: identical patterns share one (first[k] = the first step
 * with pattern k's drives), the distinct ones numbered opt-1, opt-2, ... (o1, o2, ... when
 * brief, for long plans), none a name the rig already uses. */
static void pattern_names(const struct ctx *c, const struct plan *pl, bool brief,
			  char names[][RIG_NAME_LEN], int *first)
{
	int distinct = 0;

	for (int k = 0; k < pl->pattern_count; k++) {
		int suffix = 0;

		first[k] = k;
		for (int j = 0; j < k; j++)
			if (!memcmp(pl->drive[j], pl->drive[k],
				    (size_t)c->led_count * sizeof(pl->drive[k][0]))) {
				first[k] = first[j];
				break;
			}
		if (first[k] != k) {
			memcpy(names[k], names[first[k]], RIG_NAME_LEN);
			continue;
		}
		distinct++;
		do {
			if (suffix)
				snprintf(names[k], RIG_NAME_LEN, brief ? "o%d-%d" : "opt%d-%d", suffix,
					 distinct);
			else
				snprintf(names[k], RIG_NAME_LEN, brief ? "o%d" : "opt-%d", distinct);
			suffix++;
		} while (rig_config_find_pattern(c->cfg, names[k]) >= 0);
	}
}

/* ---- the grader's grain κ under the plan ------------------------------------------------------ */

/* The rig with this plan in place of its own, as a rig including the plan file reads: the
 * rig's patterns and the plan's distinct ones, the plan's steps then the rig's silhouette
 * steps, the measuring steps placed as the file's measure line (write_plan) places them.
 * -ENOTSUP: the plan uses candidate LEDs the rig has not. */
static int rig_with_plan(const struct ctx *c, const struct plan *pl, const int *first,
			 char names[][RIG_NAME_LEN], struct rig_config *out)
{
	const struct rig_config *cfg = c->cfg;
	int pattern_of[PLAN_MAX_PATTERNS], measure_pattern = -1;

	if (channel_count(c) > cfg->lights.channel_count)
		return -ENOTSUP;
	*out = *cfg;
	out->step_count = 0;
	if (rig_config_measures_silhouette(cfg))
		measure_pattern = cfg->steps[cfg->measure_step].pattern;
	for (int k = 0; k < pl->pattern_count; k++) {
		struct rig_pattern *rp;

		if (first[k] != k) {
			pattern_of[k] = pattern_of[first[k]];
			continue;
		}
		if (out->pattern_count >= RIG_MAX_PATTERNS)
			return -E2BIG;
		rp = &out->patterns[out->pattern_count];
		memset(rp, 0, sizeof(*rp));
		snprintf(rp->name, sizeof(rp->name), "%s", names[k]);
		for (int l = 0; l < c->led_count; l++)
			rp->power[c->leds[l].channel] = pl->drive[k][l];
		pattern_of[k] = out->pattern_count++;
	}
	for (int k = 0; k < pl->pattern_count; k++)
		out->steps[out->step_count++] = (struct rig_step){ pattern_of[k], pl->exposure_us[k], 1 };
	for (int st = 0; st < cfg->step_count; st++) {
		if (!rig_config_pattern_is_silhouette(cfg, cfg->steps[st].pattern))
			continue;
		if (out->step_count >= RIG_MAX_STEPS)
			return -E2BIG;
		out->steps[out->step_count++] = cfg->steps[st];
	}
	return rig_config_place_measuring_steps(out, measure_pattern);
}

/* Grade --calibrate pearls (population seed S + 1) under the plan through the simulated rig
 * and take the grain κ their truth implies (evaluation_kappa: m_fit² = m² + 2 (κ σ_t)²), the
 * κ the grader should use with this plan. κ does not depend on the κ the grader is run with:
 * it reads the raw roughness of the fit, before the correction. */
static int calibrate_kappa(const struct ctx *c, const struct plan *pl, const int *first,
			   char names[][RIG_NAME_LEN], struct calibration *cal)
{
	struct rig_config *rc = malloc(sizeof(*rc));
	struct evaluation_row *rows = calloc((size_t)c->a.calibrate, sizeof(*rows));
	struct grader *g = NULL;
	struct grader_perturb none;
	struct rig rig;
	bool hardware = false;
	char err[2048], cache_buf[4096];
	const char *cache = cli_cache_dir(cache_buf, sizeof(cache_buf));
	int threads = evaluation_default_threads(), ret;
	double t0 = now_s();

	memset(cal, 0, sizeof(*cal));
	cal->pearls = c->a.calibrate;
	cal->seed = c->a.seed + 1;
	if (!rc || !rows) {
		free(rc);
		free(rows);
		return -ENOMEM;
	}
	ret = rig_with_plan(c, pl, first, names, rc);
	if (ret) {
		snprintf(cal->note, sizeof(cal->note), ret == -ENOTSUP ?
			 "the plan uses candidate LEDs this rig has not" : ret == -E2BIG ?
			 "the plan and the rig's silhouette steps are more than a rig holds" :
			 "no front-lit step for the colour");
		ret = 0;
		goto out;
	}
	if (!rig_config_all_sim(rc)) {
		snprintf(cal->note, sizeof(cal->note), "the rig's lights, camera and feeder are "
			 "not all simulated");
		goto out;
	}
	rc->population.seed = rc->feeder.seed = cal->seed;
	rc->population.count = rc->feeder.population = c->a.calibrate;
	ret = grader_open(&g, rc, cache, err, sizeof(err));
	if (ret) {
		cli_error(CMD, "calibration: %s", err);
		goto out;
	}
	ret = rig_open(&rig, rc, RIG_ALL, cache, err, sizeof(err));
	if (ret) {
		cli_error(CMD, "calibration: %s", err);
		goto out;
	}
	grader_perturb_default(&none);
	fprintf(stderr, "optimize: grading %d pearls (seed %llu) under the plan for its grain "
		"kappa\n", c->a.calibrate, (unsigned long long)cal->seed);
	ret = evaluation_run(g, &rig, &none, cal->seed, c->a.calibrate, threads, true, rows,
			     &hardware, err, sizeof(err));
	rig_close(&rig); /* lights off */
	if (ret) {
		cli_error(CMD, "calibration: %s", err);
		goto out;
	}
	for (int i = 0; i < c->a.calibrate; i++)
		cal->graded += rows[i].graded;
	cal->kappa = evaluation_kappa(rows, c->a.calibrate);
	cal->measured = cal->kappa.n >= CALIBRATION_MIN_KAPPA_PEARLS;
	if (!cal->measured)
		snprintf(cal->note, sizeof(cal->note), "%d of %d pearls fitted with grain enough "
			 "to tell (at least %d wanted)", cal->kappa.n, c->a.calibrate,
			 CALIBRATION_MIN_KAPPA_PEARLS);
	fprintf(stderr, "optimize: grain kappa %.3f rms, sd %.3f (n %d) in %.1f s\n",
		cal->kappa.rms, cal->kappa.sd, cal->kappa.n, now_s() - t0);
out:
	grader_close(g);
	free(rows);
	free(rc);
	return ret;
}

static void print_calibration(const struct calibration *cal)
{
	if (!cal->pearls) {
		printf("grain kappa: not measured (--calibrate 0)\n");
		return;
	}
	if (!cal->kappa.n && cal->note[0]) {
		printf("grain kappa under this plan: not measured: %s\n", cal->note);
		return;
	}
	/* the rms's standard error: sd / sqrt(n) */
	printf("grain kappa under this plan: %.3f rms, sd %.3f, from %d of %d pearls (seed %llu; "
	       "%d graded with the rig's kappa; the rms to +- %.3f)%s%s\n", cal->kappa.rms,
	       cal->kappa.sd, cal->kappa.n, cal->pearls, (unsigned long long)cal->seed,
	       cal->graded, cal->kappa.sd / sqrt(cal->kappa.n), cal->measured ? "" :
	       ": not written, ", cal->note);
}

/* ---- the contact sheet and the plot ------------------------------------------------------------- */

static int contact_sheet(struct ctx *c, const struct plan *after, const char *path)
{
	struct light_basis_scene s;
	struct sim_pearl_truth t;
	struct render_camera cam;
	struct image *basis, sheet = { 0 };
	const struct plan *rows[2] = { &c->before, after };
	bool used[PLAN_MAX_LEDS] = { false };
	int cols, ret;
	char err[512];

	ret = basis_scene(c, 0, &s, &t);
	if (ret)
		return ret;
	ret = light_basis_crop_camera(&s, 1, &cam);
	if (ret)
		return ret;
	basis = calloc((size_t)c->led_count, sizeof(*basis));
	if (!basis)
		return -ENOMEM;
	for (int r = 0; r < 2; r++)
		for (int k = 0; k < rows[r]->pattern_count; k++)
			for (int l = 0; l < c->led_count; l++)
				used[l] |= rows[r]->drive[k][l] > 0;
	for (int l = 0; l < c->led_count && !ret; l++)
		if (used[l])
			ret = light_basis_render(&s, &s.pearl, &s.blur, &cam, l, &basis[l], NULL);
	cols = rows[0]->pattern_count > rows[1]->pattern_count ? rows[0]->pattern_count :
								  rows[1]->pattern_count;
	if (!ret)
		ret = image_init(&sheet, cols * cam.width, 2 * cam.height, 3);
	for (int r = 0; r < 2 && !ret; r++)
		for (int k = 0; k < rows[r]->pattern_count; k++) {
			double g = c->pb.sensor.frame_per_radiance_us * rows[r]->exposure_us[k];

			for (int y = 0; y < cam.height; y++)
				for (int x = 0; x < cam.width; x++) {
					float *o = image_at(&sheet, k * cam.width + x, r * cam.height + y);

					for (int ch = 0; ch < 3; ch++) {
						double v = 0;

						for (int l = 0; l < c->led_count; l++)
							if (rows[r]->drive[k][l] > 0)
								v += rows[r]->drive[k][l] *
								     image_at(&basis[l], x, y)[ch];
						/* the frame value, clipped as the sensor clips */
						o[ch] = (float)fmin(1.0, g * v);
					}
				}
		}
	if (!ret) {
		ret = image_write_8bit(&sheet, path, err, sizeof(err));
		if (ret)
			cli_error(CMD, "%s", err);
	}
	for (int l = 0; l < c->led_count; l++)
		image_free(&basis[l]);
	free(basis);
	image_free(&sheet);
	return ret;
}

static int plot_trace(const struct plan_search_trace *tr, double before, const char *dat,
		      const char *png)
{
	FILE *f = fopen(dat, "w"), *gp;
	int ret;

	if (!f) {
		cli_error(CMD, "%s: %s", dat, strerror(errno));
		return -errno;
	}
	fprintf(f, "# pearlrig optimize: the best objective after each plan evaluation\n"
		   "# evaluation best_objective stage(0 greedy, 1 restarts, 2 continuous)\n");
	for (int i = 0; i < tr->count; i++)
		fprintf(f, "%d %.9g %d\n", i + 1, tr->objective[i], tr->stage[i]);
	if (fclose(f)) {
		cli_error(CMD, "%s: %s", dat, strerror(errno));
		return -EIO;
	}
	gp = popen("gnuplot", "w");
	if (!gp) {
		cli_error(CMD, "cannot run gnuplot: %s", strerror(errno));
		return -EIO;
	}
	fprintf(gp, "set terminal pngcairo size 800,500 font 'DejaVu Sans,10' noenhanced\n"
		    "set output '%s'\n"
		    "set title 'pearlrig optimize: objective over the search'\n"
		    "set xlabel 'plan evaluations'\nset ylabel 'mean CRB sigma (class widths)'\n"
		    "set logscale y\nset grid\nset key top right\n"
		    "plot '%s' using 1:($3==0?$2:1/0) with lines lw 2 title 'greedy', "
		    "'' using 1:($3==1?$2:1/0) with lines lw 2 title 'restarts', "
		    "'' using 1:($3==2?$2:1/0) with lines lw 2 title 'NLopt (powers, exposures)', "
		    "%.9g with lines dt 2 title 'the rig''s plan'\n",
		png, dat, before);
	ret = pclose(gp);
	if (ret) {
		cli_error(CMD, "gnuplot failed (status %d) drawing %s", ret, png);
		return -EIO;
	}
	return 0;
}

/* ---- the command ---------------------------------------------------------------------------------- */

static int run(struct ctx *c)
{
	struct plan_search_options so;
	struct plan_search_trace trace = { 0 };
	struct plan best;
	struct plan_eval best_eval;
	struct summary sb, sa;
	struct calibration cal;
	char names[PLAN_MAX_PATTERNS][RIG_NAME_LEN], path[RIG_PATH_LEN + 64], png[RIG_PATH_LEN + 64];
	const char *name_ptr[PLAN_MAX_PATTERNS];
	int first[PLAN_MAX_PATTERNS];
	char cache_buf[4096];
	double before_us, t_search;
	int ret;

	ret = station_load_config(CMD, c->a.rig_path, &c->cfg);
	if (ret)
		return ret;
	plan_problem_init(&c->pb);
	if (load_grades(c) || setup_leds(c) || setup_sensor(c))
		return PEARLRIG_EXIT_BAD_INPUT;
	setup_before(c);
	setup_prior(c);
	c->pb.graded_scale[0] = class_scale(c->table.luster, c->table.luster_count, true);
	c->pb.graded_scale[1] = class_scale(c->table.surface, c->table.surface_count, false);
	c->pb.settle_us = c->cfg->settle_ms * 1000.0;
	c->pb.min_direction_share = c->a.min_direction_share;
	c->pb.led_count = c->led_count;
	c->pb.pearl_count = c->a.population;
	c->pb.rank = c->rank;
	c->pb.rank_count = c->ranks;
#ifdef PEARLRIG_MPI
	c->pb.reduce = mpi_reduce;
#endif
	{
		int silhouettes = 0, room;

		for (int st = 0; st < c->cfg->step_count; st++)
			silhouettes += rig_config_pattern_is_silhouette(c->cfg,
									c->cfg->steps[st].pattern);
		room = RIG_MAX_STEPS - silhouettes;
		if (room > PEARL_FIT_MAX_PATTERNS)
			room = PEARL_FIT_MAX_PATTERNS;
		if (c->a.patterns > room) {
			cli_error(CMD, "--patterns %d: a plan holds at most %d steps, and this rig's "
				  "keeps %d silhouette step%s: at most %d front-lit patterns",
				  c->a.patterns, RIG_MAX_STEPS, silhouettes, silhouettes == 1 ? "" : "s",
				  room);
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	before_us = c->silhouette_us;
	for (int k = 0; k < c->before.pattern_count; k++)
		before_us += c->before.exposure_us[k] + c->pb.settle_us;
	if (c->a.budget_ms < 0)
		c->a.budget_ms = before_us / 1000;

	ret = sim_world_create(&c->world, &c->cfg->geometry, &c->cfg->population,
			       cli_cache_dir(cache_buf, sizeof(cache_buf)));
	if (ret) {
		cli_error(CMD, "cannot set up the simulation: %s", strerror(-ret));
		return ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_BAD_INPUT;
	}
	c->pearls = calloc((size_t)c->a.population, sizeof(*c->pearls));
	if (!c->pearls)
		return PEARLRIG_EXIT_INTERNAL;
	if (c->rank == 0)
		fprintf(stderr, "optimize: %d pearls x %d LEDs, %d rank%s\n", c->a.population,
			c->led_count, c->ranks, c->ranks > 1 ? "s" : "");
	ret = compute_basis(c);
	if (ret)
		return ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_FAILED;
	c->pb.pearls = c->pearls;
	plan_problem_pick_saturation_pearls(&c->pb);

	plan_search_options_default(&so);
	so.max_patterns = c->a.patterns;
	so.budget_us = c->a.budget_ms * 1000 - c->silhouette_us;
	so.seed = c->a.seed;
	so.restarts = c->a.restarts;
	so.continuous_evals = c->a.evals;
	so.progress = progress;
	so.user = c;
	if (!(so.budget_us > 0)) {
		if (c->rank == 0)
			cli_error(CMD, "--budget-ms %g leaves no time after the silhouette steps "
				  "(%.3f ms)", c->a.budget_ms, c->silhouette_us / 1000);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	t_search = now_s();
	ret = plan_search(&c->pb, &so, &best, &best_eval, &trace);
	t_search = now_s() - t_search;
	if (ret == -ERANGE) {
		if (c->rank == 0)
			cli_error(CMD, "no feasible plan: the budget cannot hold a pattern that does "
				  "not saturate, or no plan found reaches --min-direction-share %g",
				  c->a.min_direction_share);
		plan_search_trace_free(&trace);
		return PEARLRIG_EXIT_FAILED;
	}
	if (ret) {
		plan_search_trace_free(&trace);
		return PEARLRIG_EXIT_INTERNAL;
	}
	round_plan(&best, c->led_count);
	pattern_names(c, &best, false, names, first);
	if (!plan_fits(c, &best, names))
		pattern_names(c, &best, true, names, first);
	if (!plan_fits(c, &best, names)) {
		if (c->rank == 0)
			cli_error(CMD, "the plan's lines would pass the %d characters a rig config's "
				  "lines may hold (%d steps, %d channels): ask for fewer --patterns",
				  PLAN_LINE_MAX, best.pattern_count, channel_count(c));
		plan_search_trace_free(&trace);
		return PEARLRIG_EXIT_FAILED;
	}
	for (int k = 0; k < best.pattern_count; k++)
		name_ptr[k] = names[k];
	ret = summarise(c, &c->before, true, &sb);
	if (!ret)
		ret = summarise(c, &best, false, &sa);
	if (ret) {
		plan_search_trace_free(&trace);
		return PEARLRIG_EXIT_INTERNAL;
	}
	if (c->rank == 0) {
		print_report(c, &sb, &sa, &best, name_ptr, trace.count, t_search);
		if (c->a.calibrate > 0)
			ret = calibrate_kappa(c, &best, first, names, &cal);
		else
			memset(&cal, 0, sizeof(cal));
		if (!ret)
			print_calibration(&cal);
		if (!ret)
			ret = write_plan(c, &best, names, first, &sb, &sa, &cal);
		if (!ret) {
			snprintf(path, sizeof(path), "%s.sheet.png", c->a.out_path);
			ret = contact_sheet(c, &best, path);
		}
		if (!ret) {
			snprintf(path, sizeof(path), "%s.objective.dat", c->a.out_path);
			snprintf(png, sizeof(png), "%s.objective.png", c->a.out_path);
			ret = plot_trace(&trace, sb.approx.objective, path, png);
		}
		fprintf(stderr, "optimize: done in %.1f s\n", now_s() - c->t0);
	}
	plan_search_trace_free(&trace);
	if (!all_ok(c, !ret))
		return PEARLRIG_EXIT_FAILED;
	return PEARLRIG_EXIT_OK;
}

int cmd_optimize(int argc, char **argv)
{
	struct ctx *c = calloc(1, sizeof(*c));
	int ret;

	if (!c) {
		cli_error(CMD, "out of memory");
		return PEARLRIG_EXIT_INTERNAL;
	}
	c->t0 = now_s();
	c->ranks = 1;
	ret = parse_args(argc, argv, &c->a);
	if (ret) {
		free(c);
		return ret > 0 ? PEARLRIG_EXIT_OK : PEARLRIG_EXIT_BAD_INPUT;
	}
#ifdef PEARLRIG_MPI
	{
		int inited = 0;

		MPI_Initialized(&inited);
		if (!inited)
			MPI_Init(NULL, NULL);
		MPI_Comm_rank(MPI_COMM_WORLD, &c->rank);
		MPI_Comm_size(MPI_COMM_WORLD, &c->ranks);
	}
#endif
	ret = run(c);
	if (c->pearls)
		for (int i = 0; i < c->a.population; i++)
			plan_pearl_free(&c->pearls[i]);
	free(c->pearls);
	if (c->world)
		sim_world_destroy(c->world);
	free(c->cfg);
#ifdef PEARLRIG_MPI
	MPI_Finalize();
#endif
	free(c);
	return ret;
}
