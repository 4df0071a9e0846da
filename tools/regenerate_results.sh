#!/usr/bin/env bash
# Regenerate every committed result from the same frames, in one go: the named
# experiments (render seeds x click seeds each), the ablations, and the studies
# and figures that read the experiments' datasets. Run it when a default that
# changes frames or scores moves, so that no two figures in results/ come from
# different worlds. Renders are cached (cache/), so a rerun only recomputes.
#   tools/regenerate_results.sh            # everything (hours on 2 cores the first time)
#   tools/regenerate_results.sh experiments | ablations | studies
set -euo pipefail
cd "$(dirname "$0")/.."
./bench shell >/dev/null                     # the environment, installed if needed
py=.venv/bin/python
sb=.venv/bin/simbench
what="${1:-all}"
if [ "$what" = all ] || [ "$what" = experiments ]; then
  for e in smoke global local orientation rotate-translate stack-global stack-orientation stack-rotate-translate; do
    $sb run "$e" --out results
  done
fi
if [ "$what" = all ] || [ "$what" = ablations ]; then
  for spec in ablations/*.toml; do
    $sb ablate "$spec" --out results/ablations
  done
fi
if [ "$what" = all ] || [ "$what" = studies ]; then
  # the experiments' datasets at render seed 0, by the keys the experiments recorded
  ds() { $py - "$1" "$2" <<'PY'
import json, sys
runs = json.load(open(f"results/{sys.argv[1]}/scores.json"))["runs"]["runs"][0]
print(f"cache/datasets/{runs[sys.argv[2] + '_dataset']}")
PY
  }
  cal=$(ds global calibration); tri=$(ds global sequence)
  sine=$(ds orientation sequence); rt=$(ds rotate-translate sequence)
  $py tools/contour_study.py "$cal" "$tri" "$sine" "$rt"
  $py tools/template_contrast_study.py "$rt" "$sine" "$tri" --every 12
  $py tools/tilt_study.py "$rt"
  $py tools/focus_series_figure.py
  $py tools/wave_crosscheck.py --directions 256   # the ray renderer against the wave model (~75 min)
fi
