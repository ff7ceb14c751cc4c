#!/usr/bin/env bash
# Fuzz the capture crate's parsers for a bounded time each (default 60 s per target):
#   services/capture/fuzz/run.sh [seconds]
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Crashes land in
# fuzz/artifacts/<target>/; the corpus grows in fuzz/corpus/<target>/ (seeded with the
# .cfg files of tests/data; EGORADAR_FUZZ_MCAP=REC.mcap seeds the MCAP reader's).
set -euo pipefail
secs="${1:-60}"
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"
mkdir -p corpus/ti_cfg corpus/udp_packet corpus/dca1000_bin corpus/mcap_replay corpus/ti_uart
cp -n ../tests/data/*.cfg corpus/ti_cfg/ 2>/dev/null || true
# A small real recording seeds the MCAP reader's corpus, when one is given.
if [[ -n "${EGORADAR_FUZZ_MCAP:-}" ]]; then cp -n "$EGORADAR_FUZZ_MCAP" corpus/mcap_replay/ || true; fi
for target in ti_cfg udp_packet dca1000_bin mcap_replay ti_uart; do
    echo "== fuzzing $target for ${secs}s"
    cargo +nightly fuzz run "$target" "corpus/$target" -- -max_total_time="$secs" -max_len=65536
done
echo "== all fuzz targets ran ${secs}s without a crash"
