#!/bin/bash
# The fault-injection matrix of tests/fault_injection.rs: every process of the wheelchair
# pipeline x {SIGKILL, SIGSTOP 5 s} x {live, lossless}, one case at a time, then a table.
# Run from the repository root:
#   scripts/fault_matrix.sh              all 25 cases (the 24 + a 2 s SIGSTOP), release build (about 4 min)
#   scripts/fault_matrix.sh --ci         only the CI subset (the cases not #[ignore]d)
#   scripts/fault_matrix.sh --debug      debug build, as `cargo test --workspace` in CI
#   scripts/fault_matrix.sh recorder_    cases whose test name contains a filter (e.g. _live, sigstop)
# A failed case keeps its run directory (path in the output; delete it when done: a run's
# recording is 100-200 MB); EGORADAR_FAULT_KEEP=always keeps every one, EGORADAR_FAULT_KEEP=
# (empty) none. Exit status: cargo test's (0 when every case passed).
#
# Table columns: drained (the launcher ended by itself within 90 s of the fault), exit (its
# code), lost (frames asked minus frames estimated with ground truth; at most 2), est
# (estimated frames with ground truth), max_err_m (largest |estimated step - true step|),
# bound_m (one frame's true motion + 3 sigma at the step closest to its bound), yaw_err_deg
# (largest |estimated yaw step - true yaw step|, not asserted), metrics
# (metrics.json "frames") and metrics_ok (= est), rec (complete/files of recording*.mcap; "!"
# if one did not read to its last chunk), restarts and hung_kills of the faulted process,
# stop_poses (poses written from 1.5 s to 3.5 s into a SIGSTOP, before the launcher can have
# killed the process as hung: 0 means the pipeline paused),
# wall_s (the case's wall time), result.
set -u
cd "$(dirname "$0")/.." || exit 2
profile=(--release)
args=(--include-ignored)
filter=()
for a in "$@"; do
  case $a in
    --ci) args=() ;;
    --debug) profile=() ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    *) filter+=("$a") ;;
  esac
done
table=$(mktemp /tmp/fault-matrix.XXXXXX.tsv)
log=${table%.tsv}.log
export EGORADAR_FAULT_TABLE=$table
export EGORADAR_FAULT_KEEP=${EGORADAR_FAULT_KEEP-1}
start=$(date +%s)
cargo test "${profile[@]}" --test fault_injection -- "${args[@]}" --test-threads 1 "${filter[@]}" 2>&1 \
  | tee "$log" | grep --line-buffered -E '^test |^test result|run directory kept|check\(s\) failed'
rc=${PIPESTATUS[0]}
echo
echo "fault matrix: $(wc -l <"$table") case(s) in $(( $(date +%s) - start )) s (full output: $log)"
{
  printf 'process\tfault\tpacing\tdrained\texit\tlost\test\tmax_err_m\tbound_m\tyaw_err_deg\tmetrics\tmetrics_ok\trec\trestarts\thung_kills\tstop_poses\twall_s\tresult\n'
  cat "$table"
} | column -t -s $'\t'
rm -f "$table"
exit "$rc"
