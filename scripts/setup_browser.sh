#!/usr/bin/env bash
# Installs what the HTML report's browser test needs: Debian's Chromium (/usr/bin/chromium)
# and, for driving it, Node.js with playwright-core (pinned in build-support/browser's
# package-lock.json; it downloads no browser of its own: the check uses Debian's).
# Idempotent: present packages and an installed node_modules matching the lock are skipped.
# `make test` (through `make setup`) and `.ci/run` call it.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
DIR="$REPO/build-support/browser"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

missing=()
[ -x /usr/bin/chromium ] || missing+=(chromium)
command -v node >/dev/null 2>&1 || missing+=(nodejs)
command -v npm >/dev/null 2>&1 || missing+=(npm)
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup_browser: installing ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "setup_browser: chromium, node and npm present"
fi

# One install per checkout at a time (two make targets may start it together).
exec 9>"$DIR/.install.lock"
flock 9
want="$(sha256sum "$DIR/package-lock.json" | cut -d' ' -f1)"
stamp="$DIR/node_modules/.segbench-lock-sha256"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -d "$DIR/node_modules/playwright-core" ]; then
  echo "setup_browser: playwright-core already installed in $DIR/node_modules"
  exit 0
fi
echo "setup_browser: npm ci in $DIR"
(cd "$DIR" && npm ci --no-audit --no-fund --loglevel=error)
echo "$want" >"$stamp"
echo "setup_browser: ready ($(/usr/bin/chromium --version 2>/dev/null | head -1), node $(node --version))"
