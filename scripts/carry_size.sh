#!/usr/bin/env bash
# What a lent-GPU call would carry, measured as the device tool does (a tar of the tracked and
# untracked-not-ignored files plus the carried paths), against its 64 MiB limit: run it before a
# call whose carry changed (the forty-ninth session's first call with .gpu_cache was refused at
# 67.6 MB). Usage: bash scripts/carry_size.sh .whl .gpu_extra [.gpu_cache ...]
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
limit=$((64 * 1024 * 1024))
bytes=$( { git ls-files -z --cached --others --exclude-standard; for p in "$@"; do if [ -e "$p" ]; then find "$p" -type f -print0; fi; done; } \
  | tar --null -cf - -T - 2>/dev/null | wc -c)
for p in "$@"; do [ -e "$p" ] || echo "missing: $p (it would be removed on the device)"; done
printf '%s bytes (%.1f MB) of %s (64 MiB): %s\n' "$bytes" "$(echo "$bytes / 1000000" | bc -l)" "$limit" \
  "$([ "$bytes" -le "$limit" ] && echo fits || echo "OVER by $((bytes - limit)) bytes")"
[ "$bytes" -le "$limit" ]
