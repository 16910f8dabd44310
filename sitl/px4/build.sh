#!/usr/bin/env bash
# Build PX4's SIH quadrotor SITL for companion's landings (see sitl/px4/README.md).
#
#   sitl/px4/build.sh PX4_DIR
#
# PX4_DIR is a PX4-Autopilot checkout with its submodules (git clone --recursive), v1.16 or
# later. The build's Python tools go in a venv of their own (PX4_DIR/.venv-companion); PX4's
# generators need empy 3.x, not 4.x. The result is PX4_DIR/build/px4_sitl_sih/bin/px4.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if [ $# -ne 1 ] || [ ! -f "$1/Makefile" ] || [ ! -d "$1/boards/px4/sitl" ]; then
    echo "usage: sitl/px4/build.sh PX4_DIR  (a PX4-Autopilot checkout with its submodules)" >&2
    exit 2
fi
px4="$(cd "$1" && pwd)"
venv="$px4/.venv-companion"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q 'empy==3.3.4' kconfiglib jinja2 pyros-genmsg jsonschema future \
        pyyaml packaging numpy cmake ninja
fi
# The SIH-only board: PX4 merges it on top of default.px4board.
cp "$here/sih.px4board" "$px4/boards/px4/sitl/sih.px4board"
# PX4's version script needs a tag of its own format (v<major>.<minor>.<patch>); a snapshot
# without history has none.
git -C "$px4" describe --tags >/dev/null 2>&1 || git -C "$px4" tag v1.16.0
# A checkout assembled from snapshots has its submodules as plain folders; PX4's build rules
# depend on each one's .git and read its HEAD, so give the filled ones a repository of one
# commit.
git -C "$px4" config -f .gitmodules --get-regexp 'submodule\..*\.path' | while read -r _ sub; do
    if [ -d "$px4/$sub" ] && [ -n "$(ls -A "$px4/$sub")" ] && [ ! -e "$px4/$sub/.git" ]; then
        git -C "$px4/$sub" init -q
        git -C "$px4/$sub" add -A
        git -C "$px4/$sub" -c user.name=companion -c user.email=companion@localhost \
            commit -q -m "snapshot" --no-verify
    fi
done
export PATH="$venv/bin:$PATH"
# Without this PX4's make tries to update the submodules, which needs the network.
export GIT_SUBMODULES_ARE_EVIL=1
make -C "$px4" px4_sitl_sih -j"$(nproc)"
echo "built: $px4/build/px4_sitl_sih/bin/px4"
