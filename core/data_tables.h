/* Reference tables embedded at build time from the CSV files in data/ (tools/csv2c.awk). */
#ifndef PEARLRIG_DATA_TABLES_H
#define PEARLRIG_DATA_TABLES_H

/* A numeric table, row-major: values[row * cols + col]; column 0 is the wavelength in nm. */
struct data_table {
	const char *file;
	int cols;
	int rows;
	const double *values;
};

/* CIE 1931 2° colour-matching functions x̄ ȳ z̄, 380–780 nm at 1 nm (CVRL ciexyz31_1). */
extern const struct data_table data_ciexyz31_1;
/* CIE daylight basis S0 S1 S2, 300–830 nm at 10 nm (CIE 15:2004 Table T.2). */
extern const struct data_table data_cie_daylight_components_10nm;
/* CIE 015:2018 LED-B3 and LED-B5 relative SPDs, 380–780 nm at 5 nm. */
extern const struct data_table data_cie_led_b3_b5_5nm;

/* Linear interpolation of column col at lambda_nm; 0 outside the table's range.
 * Rows must be sorted by wavelength (they are). */
double data_table_interp(const struct data_table *t, int col, double lambda_nm);

#endif
