#!/usr/bin/env bash
# The README's test command: installs what the tests need beyond a Rust toolchain (Debian's
# chromium, for the test that loads the HTML report in a headless browser; Debian's slurm-wlm,
# started on this machine, for `rodyn bench --backend slurm`), then runs every test with the
# real data, the browser and Slurm required (a missing one fails instead of skipping).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
    echo "scripts/test.sh: installing Debian's chromium (headless browser for the report test)" >&2
    if [ "$(id -u)" = 0 ]; then
        as_root=(env)
    elif command -v sudo >/dev/null 2>&1; then
        as_root=(sudo -n env)
    else
        echo "scripts/test.sh: chromium is missing and installing it needs root or sudo" >&2
        exit 1
    fi
    "${as_root[@]}" DEBIAN_FRONTEND=noninteractive apt-get update -qq
    "${as_root[@]}" DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        chromium fonts-dejavu-core >/dev/null
fi
scripts/slurm-local.sh
RODYN_REQUIRE_DATA=1 RODYN_REQUIRE_CHROMIUM=1 RODYN_REQUIRE_SLURM=1 cargo test --workspace --locked "$@"
