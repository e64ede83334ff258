#!/bin/sh
# Regenerates bags/samples/<controller>: one short launch per controller through the real nodes
# (plant, reference, controller and recorder as separate processes, lock-step clock).
#
#   scripts/make_sample_bags.sh                 # every registered strategy
#   scripts/make_sample_bags.sh pi pwlq         # only these
#   DURATION=5 PYTHON=.venv/bin/python scripts/make_sample_bags.sh
#
# Each bag is a rosbag2 directory (metadata.yaml + MCAP) of a few hundred kB; the launcher's
# figure is not kept. A controller whose launch fails is reported and skipped; the exit code
# is then 1.
set -u
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
duration=${DURATION:-3}
if [ "$#" -gt 0 ]; then
    controllers="$*"
else
    controllers=$("$python" -c "from clutch_ros.control.base import strategy_names; print(' '.join(strategy_names()))")
fi
mkdir -p bags/samples
failed=""
for controller in $controllers; do
    out="bags/samples/$controller"
    rm -rf "$out"
    echo "== $controller"
    if "$python" -m clutch_ros launch --controller "$controller" --duration "$duration" --bag "$out" --no-plot; then
        size=$(du -sk "$out" | cut -f1)
        echo "   $out: ${size} kB"
        if [ "$size" -ge 1024 ]; then
            echo "   $out is larger than 1 MB" >&2
            failed="$failed $controller"
        fi
    else
        rm -rf "$out"
        failed="$failed $controller"
    fi
done
if [ -n "$failed" ]; then
    echo "failed:$failed" >&2
    exit 1
fi
