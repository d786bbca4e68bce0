#include "colour_report.h"

#include <math.h>
#include <stdio.h>

#include "cli.h"
#include "colour.h"

void colour_report_from_xyz(const double xyz[3], struct colour_report *r)
{
	double white[3];

	for (int c = 0; c < 3; c++)
		r->xyz[c] = xyz[c];
	colour_xyz_to_xy(xyz, r->xy);
	colour_xyz_to_srgb_linear(xyz, r->srgb_linear);
	for (int c = 0; c < 3; c++)
		r->srgb[c] = colour_srgb_encode(r->srgb_linear[c]);
	colour_d65_white_xyz(white);
	colour_xyz_to_lab(xyz, white, r->lab);
}

void colour_report_print_json(const struct colour_report *r, const char *illuminant)
{
	printf("{\"illuminant\":\"%s\",\"XYZ\":", illuminant);
	cli_print_json_array(r->xyz, 3);
	printf(",\"xy\":");
	cli_print_json_array(r->xy, 2);
	printf(",\"srgb_linear\":");
	cli_print_json_array(r->srgb_linear, 3);
	printf(",\"srgb\":");
	cli_print_json_array(r->srgb, 3);
	printf("}");
}

void colour_report_hex(const struct colour_report *r, char *buf)
{
	int v[3];

	for (int c = 0; c < 3; c++)
		v[c] = (int)lround(255.0 * r->srgb[c]);
	snprintf(buf, 8, "#%02x%02x%02x", v[0], v[1], v[2]);
}
