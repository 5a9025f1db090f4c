#!/usr/bin/env bash
# Installs the Debian packages the service tests drive for real: PostgreSQL (a throwaway
# server is started by the tests, scripts/pg-throwaway.sh) and Chromium (Playwright drives
# /usr/bin/chromium; its own browser download is not reachable). Idempotent: does nothing
# when both are there. Called by `make test`.
set -euo pipefail

need=()
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
[ ${#need[@]} -eq 0 ] && exit 0

if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO=sudo
    else
        echo "test-deps: missing ${need[*]} and not root: the tests that need them will" \
             "say so and skip" >&2
        exit 0
    fi
else
    SUDO=
fi
echo "test-deps: installing ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
