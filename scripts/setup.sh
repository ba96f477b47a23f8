#!/bin/sh
# Set up tinydrive on this machine: the system packages its stages need, then the Python package.
#
#   scripts/setup.sh demo   what `tinydrive demo` needs (a C compiler, the Arm cross-compiler and its C
#                           library, QEMU)
#   scripts/setup.sh test   the same and Chromium (the report test renders report.html headless)
#
# Missing Debian/Ubuntu packages are installed with apt-get when this runs as root; otherwise the exact
# `sudo apt-get install ...` line is printed and nothing else is done (exit 1). On other systems the
# missing tools are named. The Python package is installed editable with its test extras
# (`pip install -e ".[test]"`); where the system Python refuses pip (PEP 668, "externally managed"),
# into a virtual environment in .venv. Everything it says goes to stderr; stdout gets only the Python to use.
set -eu
exec 3>&1 1>&2
cd "$(dirname "$0")/.."
role="${1:-demo}"
case "$role" in demo|test) ;; *) echo "usage: scripts/setup.sh [demo|test]" >&2; exit 2 ;; esac

python="${PYTHON:-}"
if [ -z "$python" ]; then
    if [ -x .venv/bin/python ]; then python=.venv/bin/python
    elif command -v python3 >/dev/null 2>&1; then python=python3
    elif command -v python >/dev/null 2>&1; then python=python
    else echo "error: no python3 found: install Python 3.11 or newer" >&2; exit 1
    fi
fi
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "error: $("$python" --version 2>&1) at $(command -v "$python"): tinydrive needs Python 3.11 or newer" >&2
    exit 1
fi

# what each stage needs -> the Debian package that provides it
missing=""
need() {  # need TOOL PACKAGE: a command on PATH
    command -v "$1" >/dev/null 2>&1 || missing="$missing $2"
}
need_package() {  # need_package PACKAGE FILE: a library: the package where dpkg knows packages, else the file
    if command -v dpkg-query >/dev/null 2>&1; then
        dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed" || missing="$missing $1"
    else
        [ -e "$2" ] || missing="$missing $1"
    fi
}
need cc gcc
need_package libc6-dev /usr/include/stdio.h
need arm-none-eabi-gcc gcc-arm-none-eabi
need_package libnewlib-arm-none-eabi /usr/lib/arm-none-eabi/include/string.h
need qemu-system-arm qemu-system-arm
if [ "$role" = test ]; then need chromium chromium; fi

install_packages() {  # PACKAGES...
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "error: missing: $*; install them with your system's package manager (they are the Debian" \
             "package names) and run this again" >&2
        exit 1
    fi
    if [ "$(id -u)" -ne 0 ]; then
        echo "error: missing system packages: $*; install them with" >&2
        echo "  sudo apt-get update && sudo apt-get install -y --no-install-recommends $*" >&2
        echo "and run this again (nothing else was done)" >&2
        exit 1
    fi
    echo "installing system packages: $*"
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "$@"
}
if [ -n "$missing" ]; then
    # shellcheck disable=SC2086
    install_packages $missing
fi

externally_managed() {
    "$python" - <<'PY'
import sys, sysconfig, pathlib
managed = pathlib.Path(sysconfig.get_path("stdlib"), "EXTERNALLY-MANAGED").exists()
sys.exit(0 if managed and sys.prefix == sys.base_prefix else 1)
PY
}
if externally_managed; then
    if ! "$python" -c 'import venv, ensurepip' >/dev/null 2>&1; then
        version="$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
        install_packages "python$version-venv"
    fi
    echo "the system Python is externally managed: installing into .venv"
    "$python" -m venv .venv
    python=.venv/bin/python
fi

"$python" -m pip install -e ".[test]"
echo "tinydrive is installed for $python (the command: $(dirname "$(command -v "$python")")/tinydrive)"
echo "$python" >&3
