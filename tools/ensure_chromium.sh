#!/usr/bin/env bash
# Install Debian's chromium for the HTML map's browser test when it is missing.
# Needs root (or password-less sudo); otherwise it only says so, and the browser test
# skips outside CI (under CI=true a missing browser fails that test).
set -u
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if sudo -n true 2>/dev/null; then SUDO="sudo -n"; else
    echo "chromium not found and no root: the HTML browser test will be skipped" >&2; exit 0
  fi
fi
echo "installing chromium (Debian package) for the browser test..." >&2
$SUDO apt-get update -qq >/dev/null 2>&1 || true
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null 2>&1 \
  || echo "could not install chromium: the HTML browser test will be skipped (fails under CI)" >&2
exit 0
