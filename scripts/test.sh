#!/usr/bin/env bash
# The README's test command: installs what the tests need beyond a Rust toolchain (Debian's
# chromium, for the test that loads the HTML report in a headless browser; the DejaVu font the
# plots label with; Debian's slurm-wlm, started on this machine, for `rodyn bench --backend
# slurm`; PyPI's mcap, mcap-ros2-support and rosbags, which write the bag tests' bags), then runs
# every test with the real data, the browser, Slurm and the bag writers required (a missing
# one fails instead of skipping).
set -euo pipefail
cd "$(dirname "$0")/.."
packages=()
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
    packages+=(chromium)
fi
if [ ! -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]; then
    packages+=(fonts-dejavu-core)
fi
need_bags=0
if ! python3 -c "import mcap_ros2.writer, rosbags.rosbag1" >/dev/null 2>&1; then
    need_bags=1
    if ! python3 -m pip --version >/dev/null 2>&1; then
        packages+=(python3-pip)
    fi
fi
if [ ${#packages[@]} -gt 0 ]; then
    echo "scripts/test.sh: installing Debian's ${packages[*]}" >&2
    if [ "$(id -u)" = 0 ]; then
        as_root=(env)
    elif command -v sudo >/dev/null 2>&1; then
        as_root=(sudo -n env)
    else
        echo "scripts/test.sh: ${packages[*]} missing and installing needs root or sudo" >&2
        exit 1
    fi
    "${as_root[@]}" DEBIAN_FRONTEND=noninteractive apt-get update -qq
    "${as_root[@]}" DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        "${packages[@]}" >/dev/null
fi
if [ $need_bags = 1 ]; then
    # The maintained MCAP / ROS 2 writers the bag tests write their bags with.
    echo "scripts/test.sh: installing mcap, mcap-ros2-support and rosbags from PyPI" >&2
    bags=(mcap==1.6.0 mcap-ros2-support==0.6.0 rosbags==0.10.9)
    python3 -m pip install --quiet "${bags[@]}" 2>/dev/null ||
        python3 -m pip install --quiet --break-system-packages "${bags[@]}"
fi
scripts/slurm-local.sh
# The field's SIMD twin tests must test the SIMD kernel where the CPU has one.
simd=0
if [ "$(uname -m)" = aarch64 ] || { grep -qw avx2 /proc/cpuinfo && grep -qw fma /proc/cpuinfo; } 2>/dev/null; then
    simd=1
fi
RODYN_REQUIRE_SIMD=$simd RODYN_REQUIRE_BAGS=1 RODYN_REQUIRE_DATA=1 RODYN_REQUIRE_CHROMIUM=1 RODYN_REQUIRE_SLURM=1 cargo test --workspace --locked "$@"
