/* The colour of a spectrum as the commands print it. */
#ifndef PEARLRIG_COLOUR_REPORT_H
#define PEARLRIG_COLOUR_REPORT_H

struct colour_report {
	double xyz[3];
	double xy[2];
	double srgb_linear[3];
	double srgb[3];
	double lab[3]; /* against the D65 white */
};

void colour_report_from_xyz(const double xyz[3], struct colour_report *report);

/* {"illuminant":"D65","XYZ":[..],"xy":[..],"srgb_linear":[..],"srgb":[..]} */
void colour_report_print_json(const struct colour_report *report, const char *illuminant);

/* "#rrggbb" of the encoded sRGB, clamped. buf: at least 8 bytes. */
void colour_report_hex(const struct colour_report *report, char *buf);

#endif
