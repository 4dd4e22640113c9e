#!/usr/bin/env bash
# Checks a segbench HTML report in headless Chromium (build-support/browser/check_report.mjs):
#   scripts/browser_check.sh REPORT.html SCREENSHOT.png [--rows N] [--branch-rows N] [--min-images N]
# Exit 0 when the page loads without console errors, every image decodes and the tables have
# the given rows; prints a JSON summary. Needs scripts/setup_browser.sh first.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
DIR="$REPO/build-support/browser"
if [ ! -d "$DIR/node_modules/playwright-core" ] || [ ! -x "${CHROMIUM:-/usr/bin/chromium}" ]; then
  echo "browser_check: Chromium or playwright-core missing; run 'bash scripts/setup_browser.sh'" >&2
  exit 3
fi
exec node "$DIR/check_report.mjs" "$@"
