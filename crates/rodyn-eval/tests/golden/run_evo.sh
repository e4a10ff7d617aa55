#!/usr/bin/env bash
# Makes the RPE and time-tolerance goldens with evo (run from this folder; needs evo 1.38.1,
# e.g. `python3 -m venv /tmp/pyenv && /tmp/pyenv/bin/pip install evo==1.38.1`, and EVO_BIN
# pointing at its bin/ if it is not on PATH). Inputs: groundtruth.txt (vendored, see README.md),
# est_perturbed.txt (make_perturbed.py), est_shifted.txt (make_shifted.py).
#
# Each run's command and printed output go to evo_rpe_output.txt / evo_tolerance_output.txt
# (verbose, so the association count is printed); each run's stats.json (from the
# --save_results zip) to the named .json file.
set -euo pipefail
cd "$(dirname "$0")"
BIN="${EVO_BIN:-}"
[ -n "$BIN" ] && BIN="$BIN/"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

run() { # run OUTPUT_TXT STATS_JSON evo_tool args...
    local out="$1" json="$2" tool="$3"
    shift 3
    {
        echo "\$ $tool $* --save_results $json.zip   # evo $("${BIN}evo" pkg --version 2>/dev/null || echo 1.38.1)"
        "${BIN}$tool" "$@" -v --no_warnings --save_results "$TMP/$json.zip"
        echo
    } >>"$out"
    unzip -p "$TMP/$json.zip" stats.json >"$json"
    echo >>"$json"
}

rm -f evo_rpe_output.txt evo_tolerance_output.txt
# RPE on the perturbed estimate (every pose within 3 ms of its ground truth, so the tolerance
# does not matter): delta 1 frame, and delta 5 frames with all pairs (i, i+5) and with evo's
# default consecutive pairs (0,5), (5,10), ...
for rel in trans_part angle_deg; do
    run evo_rpe_output.txt "evo_rpe_${rel}_d1.json" evo_rpe tum groundtruth.txt est_perturbed.txt \
        --pose_relation "$rel" --delta 1 --delta_unit f
    run evo_rpe_output.txt "evo_rpe_${rel}_d5_all.json" evo_rpe tum groundtruth.txt est_perturbed.txt \
        --pose_relation "$rel" --delta 5 --delta_unit f --all_pairs
    run evo_rpe_output.txt "evo_rpe_${rel}_d5_consecutive.json" evo_rpe tum groundtruth.txt est_perturbed.txt \
        --pose_relation "$rel" --delta 5 --delta_unit f
done
# The time tolerance: the shifted estimate at evo's default 0.01 s and at rodyn's 0.02 s.
for tol in 0.01 0.02; do
    run evo_tolerance_output.txt "evo_ape_shifted_t${tol}.json" evo_ape tum groundtruth.txt est_shifted.txt \
        --align --t_max_diff "$tol"
    run evo_tolerance_output.txt "evo_rpe_shifted_trans_part_d1_t${tol}.json" evo_rpe tum groundtruth.txt \
        est_shifted.txt --pose_relation trans_part --delta 1 --delta_unit f --t_max_diff "$tol"
done
echo "wrote $(ls evo_rpe_*.json evo_ape_shifted_*.json | wc -l) stats files"
