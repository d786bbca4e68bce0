/* Uniform wavelength grids (see spectrum.h). */
#include <errno.h>
#include <limits.h>
#include <math.h>

#include "spectrum.h"

/* How far (in steps) (stop - start) / step may be from an integer for stop to be kept. */
#define GRID_STOP_SLACK 1e-9

int wavelength_grid_init(struct wavelength_grid *grid, double start_nm, double stop_nm,
			 double step_nm)
{
	double steps, whole;

	if (!grid || !isfinite(start_nm) || !isfinite(stop_nm) || !isfinite(step_nm))
		return -EINVAL;
	if (step_nm <= 0.0 || start_nm > stop_nm || start_nm <= 0.0)
		return -EINVAL;

	steps = (stop_nm - start_nm) / step_nm;
	whole = round(steps);
	if (fabs(steps - whole) > GRID_STOP_SLACK)
		whole = floor(steps);
	/* Also catches steps = inf (a step so small the division overflows). */
	if (!(whole < (double)INT_MAX))
		return -EINVAL;

	grid->start_nm = start_nm;
	grid->step_nm = step_nm;
	grid->count = (int)whole + 1;
	return 0;
}
