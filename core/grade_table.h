/* The grade table (issue 6): how a lab turns a pearl's physical parameters into GIA-style
 * factor classes and an overall grade. Read from an INI file (libinih; config/grades.ini is
 * shipped and documented there, docs/model.md "Grading" explains every threshold) so a lab can
 * edit the thresholds without rebuilding.
 *
 * Factors: size (rounded down to size_step_mm, GIA's 0.5 mm steps), shape class (from the
 * vision's silhouette), body colour name (from the diffuse albedo's CIELAB), overtone name
 * (from the interference colour's hue, "none" when weak), luster class (from the outer
 * surface's Beckmann roughness m: a smoother surface gives a sharper, brighter highlight),
 * surface class (from the density of blemishes seen). The overall grade is the first grade in
 * file order whose every requirement holds; the last grade has none and catches the rest.
 *
 * Class bounds: a value exactly on a bound belongs to the better class (luster: m <= bound;
 * surface: density <= bound; size: 7.5 mm is in the 7.5 step). Colour boxes include both ends
 * of every range; where boxes touch or overlap, the earlier one in the file wins. */
#ifndef PEARLRIG_GRADE_TABLE_H
#define PEARLRIG_GRADE_TABLE_H

#include <stdbool.h>
#include <stddef.h>

#include "vision.h"

#define GRADE_NAME_LEN 32
#define GRADE_MAX_CLASSES 8
#define GRADE_MAX_GRADES 8
#define GRADE_MAX_COLOURS 12

/* The names grade_classify gives when no box of the table matches a colour, and when the
 * interference is too weak (chroma below overtone_min_chroma) to name an overtone. Reserved:
 * a table may not name a colour either. */
#define GRADE_COLOUR_OTHER "other"
#define GRADE_OVERTONE_NONE "none"

/* What grading reads: fitted parameters (or, for evaluation, the sim's truth). */
struct grade_inputs {
	double diameter_mm;
	enum pearl_shape_class shape;
	double albedo_rgb[3];          /* diffuse albedo, linear sRGB, as the image shows it: the
					* body albedo times the diffuse strength (what
					* pearl_fit's FIT_ALBEDO_* estimate; the renderer's
					* body_rgb x diffuse_strength) */
	double interference_rgb[3];    /* the luminous body's colour at normal view, linear
					* sRGB, already scaled by the interference strength
					* (strength x the nacre body table at 0 deg, reduced
					* under D65) */
	double roughness_m;            /* Beckmann m */
	double blemish_density_per_mm2;
};

/* A threshold class: name and the bound on its parameter (luster: the largest roughness m of
 * the class, classes from best to worst; surface: the largest blemish density). Bounds
 * increase strictly; the last class's bound is +inf (it takes every worse value). */
struct grade_class {
	char name[GRADE_NAME_LEN];
	double bound;
};

/* A body colour or overtone name: the CIELAB box of the colour it names (L* lightness,
 * C*ab chroma, h hue angle in degrees, the hue range may wrap through 0: hue_min_deg >
 * hue_max_deg means h >= hue_min_deg or h <= hue_max_deg). Ranges include both ends; max may
 * be +inf. First match wins. */
struct grade_colour {
	char name[GRADE_NAME_LEN];
	double l_min, l_max, chroma_min, chroma_max, hue_min_deg, hue_max_deg;
};

/* An overall grade's requirements: the worst luster and surface classes allowed (index into
 * the class lists; -1 = any), and optionally the shapes allowed (bit mask of
 * 1 << enum pearl_shape_class; 0 = any). */
struct grade_rule {
	char name[GRADE_NAME_LEN];
	int luster_worst;
	int surface_worst;
	unsigned shapes;
};

struct grade_table {
	char path[1024];
	double size_step_mm;
	int luster_count;
	struct grade_class luster[GRADE_MAX_CLASSES];
	int surface_count;
	struct grade_class surface[GRADE_MAX_CLASSES];
	int body_colour_count;
	struct grade_colour body_colour[GRADE_MAX_COLOURS];
	int overtone_count;
	struct grade_colour overtone[GRADE_MAX_COLOURS];
	double overtone_min_chroma;   /* below: overtone "none" */
	int grade_count;
	struct grade_rule grade[GRADE_MAX_GRADES];
};

/* Read the table. Returns 0; -EINVAL with "file:line: what" in err (unknown section or key,
 * a key set twice, a section given twice, bad number, classes out of order, a grade naming an
 * unknown class or shape, a grade no pearl can reach, the last grade with requirements, more
 * entries than the limits above; what is missing altogether — no grades, no luster classes —
 * names the file's last line); -ENOENT etc. with "file: reason". On error *table is left
 * unchanged. */
int grade_table_load(const char *path, struct grade_table *table, char *err, size_t err_len);

/* The classes of one pearl. */
struct grade_result {
	double size_mm;               /* diameter rounded down to the size step (NaN when the
				       * diameter is not a positive number) */
	enum pearl_shape_class shape;
	char body_colour[GRADE_NAME_LEN];
	char overtone[GRADE_NAME_LEN];
	int luster;                   /* index into table->luster */
	int surface;                  /* index into table->surface */
	int grade;                    /* index into table->grade */
	/* how far inside its class each graded parameter sits: the distance to the nearest class
	 * bound divided by the parameter's scale (luster: in ln m; surface: in density), so 0
	 * is on a boundary; used with uncertainties for a confidence. +inf for a table of one
	 * class. */
	double luster_margin, surface_margin;
	/* the colours named: L*, C*ab, h (degrees) under D65 of albedo_rgb and
	 * interference_rgb, the scores behind the names */
	double body_lch[3], overtone_lch[3];
};

/* Classify. A roughness that is not a positive number, or a density that is negative or not
 * a number, puts the pearl in the worst class of that factor with margin 0: missing data never
 * earns a better grade. Colours that are not numbers are GRADE_COLOUR_OTHER. */
void grade_classify(const struct grade_table *table, const struct grade_inputs *in,
		    struct grade_result *out);

/* The chance the grade is right given Gaussian uncertainties of ln m and of the blemish
 * density (standard errors, independent): the probability that both stay inside the bounds
 * that decide the grade, i.e. that the true values give the grade grade_classify gives. In
 * closed form: the sum, over every (luster class, surface class) pair the table maps to that
 * grade for this shape, of the product of the two class probabilities, each a difference of
 * normal CDFs (erfc). A value exactly on a deciding bound with the other parameter far inside
 * its class gives 0.5; a standard error of 0 gives 1. It falls as either standard error grows
 * where the grade's region about the pearl is a rectangle; beside a corner another grade
 * takes (the shipped AA around AAA's excellent x clean) a larger error can truly raise it
 * (docs/model.md, "Grading"). In [0, 1]; 0 for inputs grade_classify calls missing or a
 * negative or NaN standard error. */
double grade_confidence(const struct grade_table *table, const struct grade_inputs *in,
			double ln_roughness_stderr, double blemish_density_stderr);

#endif
