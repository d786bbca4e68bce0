#!/bin/sh
# The grader's speed against its accuracy (issue 6): bench_grade on the same simulated pearls
# under each setting of the fitter's options below (BENCH_GRADE_FIT, the names a rig's
# [grading] takes), one line per setting into OUT/grade.dat, a table on stdout, and
# docs/speed-accuracy-grade.png by tools/chart-grade.gp. `make chart-grade` runs it.
#   tools/chart-grade.sh BENCH_GRADE_BINARY OUT [COUNT [SEED]]
# CHART_GRADE_REUSE=1: a setting whose log (OUT/grade-LABEL.txt) is there is read, not rerun.
# grade.dat: 1 label, 2 median CPU ms a pearl (one core), 3 median evaluations, 4 pearls,
#            5 gradable, 6 luster class right, 7 median |l error|, 8 largest |l error|,
#            9 surface class right, 10 the options
set -eu
bench=$1
out=$2
count=${3:-40}
seed=${4:-77}
mkdir -p "$out"
dat=$out/grade.dat
: > "$dat"

# label|options: the default first; each other changes one thing (κ set where the grain's
# correction depends on it: with the full-resolution refit κ is 0.4, docs/model.md), the
# last two the cheapest changes that kept the accuracy together
settings='default|
full-res-refit|grain_full_res=1,grain_kappa=0.4
refit-every-grainy|grain_full_res=1,grain_kappa=0.4,full_res_min_broadening=0
no-grain-tilt|grain_normals=0
evals-30|max_evaluations=30
evals-120|max_evaluations=120
one-start|starts=1
no-lean|fit_lean=0
downsample-3|downsample=3
downsample-4|downsample=4
evals-30-one-start|max_evaluations=30,starts=1
evals-30-one-start-ds3|max_evaluations=30,starts=1,downsample=3'

printf '%-20s %9s %6s %9s %7s %8s %8s %8s  %s\n' setting "CPU ms" evals gradable luster \
	"|dl| med" "|dl| max" surface options
echo "$settings" | while IFS='|' read -r label opts; do
	log=$out/grade-$label.txt
	if [ -z "${CHART_GRADE_REUSE:-}" ] || [ ! -s "$log" ]; then
		BENCH_GRADE_NO_BATCH=1 BENCH_GRADE_FIT=$opts "$bench" "$count" none "$seed" \
			> "$log" 2>&1 || { echo "chart-grade: $label failed (see $log)" >&2; exit 1; }
	fi
	awk -v label="$label" -v opts="${opts:-none}" '
		/one core, per pearl/ { cpu = $(NF - 6) }
		/model evaluations per pearl/ { ev = $NF }
		/gradable \(status ok\)/ { ok = $(NF - 2); n = $NF }
		/luster class right/ { lr = $(NF - 7) }
		/median \|l error\|/ { le = $4; lm = $6; sub(/\)/, "", lm) }
		/surface class right/ { sr = $(NF - 2) }
		END {
			if (cpu == "") { print "chart-grade: no result for " label > "/dev/stderr"; exit 1 }
			printf "%s %s %s %s %s %s %s %s %s %s\n", label, cpu, ev, n, ok, lr + 0,
			       le == "" ? "nan" : le, lm == "" ? "nan" : lm, sr + 0, opts
		}' "$log" >> "$dat"
	tail -n 1 "$dat" | awk '{ printf "%-20s %9.1f %6d %4d of %2d %7d %8.4f %8.4f %8d  %s\n",
		$1, $2, $3, $5, $4, $6, $7, $8, $9, $10 }'
done
