#!/usr/bin/env bash
# Installs the Debian packages named as arguments that this machine lacks (as root, with
# apt-get), or says exactly what to install and fails. `make install` and `make test` run it
# before anything else, so a fresh machine needs only Python 3.11 and make.
set -euo pipefail

missing=()
if command -v dpkg >/dev/null 2>&1; then
  for pkg in "$@"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
else
  echo "system-packages: no dpkg here; the tests need the Debian packages: $*" >&2
  exit 1
fi
((${#missing[@]})) || exit 0

if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
  echo "system-packages: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "system-packages: missing Debian packages; install them with:" >&2
  echo "  sudo apt-get install -y --no-install-recommends ${missing[*]}" >&2
  exit 1
fi
