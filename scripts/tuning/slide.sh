#!/bin/bash
# One-sided fields (docs/METHOD.md, "One-sided slides"): is the field rows' range bias on damaged cars (docs/RESULTS.md,
# "Where the damage's cost goes") made by fields that slide cars' points towards the sensor? The variant
# `[field] slide = SLIDE` (`away`: dents only; `toward`: bulges only) of scripts/tuning/variant.sh, as row SLIDE.
# Usage: scripts/tuning/slide.sh BENCH SEED OUT [SLIDE]   (VFIELD: the binary to use; rerun to continue)
set -euo pipefail
SLIDE=${4:-away}
exec "$(dirname "$0")/variant.sh" "$1" "$2" "$3" "$SLIDE" "slide = \"$SLIDE\""
