#!/usr/bin/env bash
# Install gripperd as a systemd service on the bench PC (docs/bench-setup.md).
#
#   sudo scripts/install-service.sh [--dry-run] [--python /usr/bin/python3]
#   sudo make install-service [ARGS=--dry-run]
#
# What it does, each step skipped when already done (safe to run again, e.g. after `git pull`;
# the package itself is always reinstalled):
#   - the system user `gripperd` (no login shell, no home), member of `dialout` (serial ports)
#   - the package into /opt/gripperd/venv (a venv of a system interpreter: the service's
#     ProtectHome= hides /root and /home, so pyenv/home interpreters cannot work)
#   - /usr/local/bin/gripperd and gripperctl -> the venv's entry points
#   - /etc/gripperd: rig.toml and paper.toml from config/; without config/rig.toml, sim.toml and a
#     rig.toml that extends it (the SIMULATED rig, with a warning).  A file already in /etc/gripperd
#     that differs is kept: the new one is written beside it as FILE.dist
#   - the unit into /etc/systemd/system, the udev rule into /etc/udev/rules.d, daemon-reload
# It never enables or starts the service: run the latency test first, then `systemctl enable --now`.
# --dry-run prints every command instead of running it (no root needed).
set -euo pipefail
umask 022

SRC=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PREFIX=/opt/gripperd
VENV=$PREFIX/venv
ETC=/etc/gripperd
UNIT_DIR=/etc/systemd/system
UDEV_DIR=/etc/udev/rules.d
BIN_DIR=/usr/local/bin
USER_NAME=gripperd
SERIAL_GROUP=dialout
PYTHON=/usr/bin/python3
DRY=0

usage() { sed -n '2,18s/^# \{0,1\}//p' "${BASH_SOURCE[0]}"; }

while (($#)); do
    case $1 in
        --dry-run|-n) DRY=1 ;;
        --python) PYTHON=${2:?--python needs a path}; shift ;;
        --python=*) PYTHON=${1#--python=} ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install-service.sh: unknown argument '$1' (try --help)" >&2; exit 2 ;;
    esac
    shift
done

say() { printf '==> %s\n' "$*"; }
warn() { printf 'WARNING: %s\n' "$*" >&2; }
die() { printf 'install-service.sh: %s\n' "$*" >&2; exit 1; }
# run CMD...: run it, or under --dry-run print it (shell-quoted) and do nothing.
run() {
    if ((DRY)); then
        printf '+'; printf ' %q' "$@"; printf '\n'
    else
        "$@"
    fi
}

# install_file SRC DEST: copy with mode 0644 root:root unless DEST already has that content;
# config files an operator may have edited are never overwritten (the new one goes to DEST.dist).
install_file() {
    local src=$1 dest=$2 keep=${3:-}
    if [[ -f $dest ]] && cmp -s "$src" "$dest"; then
        say "$dest is up to date"
    elif [[ -f $dest && $keep == keep ]]; then
        warn "$dest differs from $src: kept; the new version goes to $dest.dist"
        run install -m 0644 -o root -g root "$src" "$dest.dist"
    else
        run install -D -m 0644 -o root -g root "$src" "$dest"
    fi
}

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
((DRY)) && say "dry run: nothing is changed"
((DRY)) || ((EUID == 0)) || die "must run as root (sudo make install-service), or try --dry-run"

# --- the interpreter: >= 3.11, and not under a path the unit hides (ProtectHome=yes) --------
[[ -x $PYTHON ]] || die "no interpreter at $PYTHON (apt-get install python3 python3-venv, or --python)"
base=$("$PYTHON" -c 'import os, sys; print(os.path.realpath(sys.base_prefix))') \
    || die "$PYTHON does not run"
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "$PYTHON is older than Python 3.11"
case $base/ in
    /home/*|/root/*|/run/user/*)
        msg="$PYTHON lives in $base, hidden from the service by ProtectHome=yes; use a system"
        msg+=" interpreter (Debian 12: apt-get install python3-venv; --python /usr/bin/python3)"
        if ((DRY)); then warn "$msg (a real run stops here)"; else die "$msg"; fi ;;
esac
say "interpreter $PYTHON (base $base)"

# --- the user -------------------------------------------------------------------------------
if getent passwd "$USER_NAME" >/dev/null; then
    say "user $USER_NAME exists"
    if id -nG "$USER_NAME" | tr ' ' '\n' | grep -qx "$SERIAL_GROUP"; then
        say "user $USER_NAME is in $SERIAL_GROUP"
    else
        run usermod -a -G "$SERIAL_GROUP" "$USER_NAME"
    fi
else
    nologin=$(command -v nologin || echo /usr/sbin/nologin)
    run useradd --system --user-group --groups "$SERIAL_GROUP" --no-create-home \
        --home-dir /nonexistent --shell "$nologin" --comment "gripperd force-control daemon" \
        "$USER_NAME"
fi

# --- the package ----------------------------------------------------------------------------
if [[ -x $VENV/bin/python ]]; then
    say "venv $VENV exists"
else
    run "$PYTHON" -m venv "$VENV"
fi
# build from a copy, so that no root-owned build/ or *.egg-info is left in the checkout
stage=$work/src
run mkdir "$stage"
run cp -r "$SRC/pyproject.toml" "$SRC/README.md" "$SRC/gripperd" "$SRC/drivers" "$SRC/config" \
    "$stage/"
# the DAQ driver's C core is built with the firmware's frame codec (firmware/src/proto.c)
run mkdir "$stage/firmware"
run cp -r "$SRC/firmware/src" "$SRC/firmware/include" "$stage/firmware/"
run find "$stage" -name __pycache__ -prune -exec rm -rf {} +
run "$VENV/bin/python" -m pip install --quiet --upgrade pip
run "$VENV/bin/python" -m pip install --quiet "$stage"
# same version number, new code: reinstall the package itself (not its dependencies)
run "$VENV/bin/python" -m pip install --quiet --no-deps --force-reinstall "$stage"
for exe in gripperd gripperctl; do
    if [[ $(readlink "$BIN_DIR/$exe" 2>/dev/null) == "$VENV/bin/$exe" ]]; then
        say "$BIN_DIR/$exe -> $VENV/bin/$exe"
    else
        run ln -sfn "$VENV/bin/$exe" "$BIN_DIR/$exe"
    fi
done
install_file "$SRC/docs/bench-setup.md" "$PREFIX/docs/bench-setup.md"

# --- configuration --------------------------------------------------------------------------
[[ -d $ETC ]] || run install -d -m 0755 -o root -g root "$ETC"
install_file "$SRC/config/paper.toml" "$ETC/paper.toml" keep
# sim.toml too: the simulated rig, and the default of the command line (gripperd design, ...)
install_file "$SRC/config/sim.toml" "$ETC/sim.toml" keep
if [[ -f $SRC/config/rig.toml ]]; then
    install_file "$SRC/config/rig.toml" "$ETC/rig.toml" keep
else
    warn "no config/rig.toml in $SRC: installing sim.toml; $ETC/rig.toml extends it, so the" \
         "service runs the SIMULATED rig until you write the bench's rig.toml"
    if [[ -f $ETC/rig.toml ]]; then
        say "$ETC/rig.toml exists: kept"
    else
        stub=$work/rig.toml
        printf '%s\n' \
            "# Written by scripts/install-service.sh: the repository had no config/rig.toml." \
            "# This runs the SIMULATED rig. Replace it with the bench's configuration." \
            'extends = "sim.toml"' >"$stub"
        install_file "$stub" "$ETC/rig.toml"
    fi
fi

# --- systemd unit and udev rule -------------------------------------------------------------
install_file "$SRC/systemd/gripperd.service" "$UNIT_DIR/gripperd.service"
install_file "$SRC/systemd/60-gripperd.rules" "$UDEV_DIR/60-gripperd.rules"
if command -v udevadm >/dev/null; then
    run udevadm control --reload-rules
    run udevadm trigger --action=change --subsystem-match=misc --sysname-match=cpu_dma_latency
else
    warn "no udevadm: the udev rule applies from the next boot"
fi
if [[ -c /dev/cpu_dma_latency ]]; then  # now, in case udev is not running
    run chgrp "$USER_NAME" /dev/cpu_dma_latency
    run chmod 0660 /dev/cpu_dma_latency
fi
if [[ -d /run/systemd/system ]]; then
    run systemctl daemon-reload
else
    warn "systemd is not running here: skipped systemctl daemon-reload"
fi

((DRY)) && done_msg="dry run complete" || done_msg="installed"
cat <<EOF
==> $done_msg. Next (docs/bench-setup.md), with the amplifier disabled:
      sudo $BIN_DIR/gripperd latency-test --seconds 60
      sudo systemctl enable --now gripperd
      systemctl status gripperd; journalctl -u gripperd -f
    clients: add operators to group $USER_NAME; GRIPPERD_ENDPOINT=ipc:///run/gripperd/command.sock
    GRIPPERD_TELEMETRY=ipc:///run/gripperd/telemetry.sock
EOF
