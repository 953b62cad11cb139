#!/bin/bash
# Install elsd on a bench PC: users and groups, the package in a venv under /opt/elsd, the
# configuration under /etc/elsd (an existing one is kept), the systemd units, the real-time
# limits and the CAN network configuration. See deploy/README.md.
#
#   deploy/install.sh [--dry-run] [--enable] [--emulator] [--from PATH] [--root DIR]
#
#   --dry-run    print every step, change nothing
#   --enable     also enable and start systemd-networkd and elsd.service (and, with
#                --emulator, plant-emulator.service); without it nothing is enabled or started.
#                The daemon comes up in IDLE with the drive disabled either way.
#   --emulator   bench without hardware: vcan0 (networkd), plant-emulator.service, and
#                elsd.service and /etc/elsd/elsd.yaml bound to vcan0 instead of can0
#   --from PATH  what pip installs: a wheel or a project folder (default: this checkout)
#   --root DIR   install into the system tree at DIR instead of / (an image being built):
#                files go under DIR; useradd, chown and pip run in `chroot DIR`
#
# pip takes its usual environment: an offline bench installs from a folder of wheels with
# PIP_NO_INDEX=1 PIP_FIND_LINKS=/path/to/wheels deploy/install.sh
# Exit status: 0 done; 1 a step failed (named on stderr); 2 usage.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
dry_run=no
enable=no
emulator=no
src=$(dirname "$here")
root=/

die() { echo "install.sh: $*" >&2; exit 1; }
help_text() { sed -n '6,16s/^# \{0,1\}//p' "${BASH_SOURCE[0]}"; }
usage() { help_text >&2; exit 2; }

while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=yes ;;
        --enable) enable=yes ;;
        --emulator) emulator=yes ;;
        --from) [ $# -ge 2 ] || usage; src=$2; shift ;;
        --root) [ $# -ge 2 ] || usage; root=$2; shift ;;
        -h | --help) help_text; exit 0 ;;
        *) echo "install.sh: unknown option '$1'" >&2; usage ;;
    esac
    shift
done

[ -d "$root" ] || die "--root $root: no such folder"
root=$(cd "$root" && pwd)
[ -e "$src" ] || die "--from $src: no such file or folder"
src=$(cd "$(dirname "$src")" && pwd)/$(basename "$src")
if [ "$dry_run" = no ] && [ "$(id -u)" != 0 ]; then
    die "needs root (users, /opt, /etc, systemd); --dry-run shows the steps"
fi

# Paths on the target system, and where this run writes them.
venv=/opt/elsd
etc=/etc/elsd
target() { if [ "$root" = / ]; then printf '%s\n' "$1"; else printf '%s%s\n' "$root" "$1"; fi; }

step() { echo "install.sh: $*"; }
# run: a command, or with --dry-run only what it would be. in_target: the same in the target
# system (`chroot DIR` under --root), for commands that read its users or install into it.
run() {
    if [ "$dry_run" = yes ]; then
        printf 'would run:'; printf ' %q' "$@"; printf '\n'
    else
        "$@" || die "failed: $*"
    fi
}
in_target() { if [ "$root" = / ]; then run "$@"; else run chroot "$root" "$@"; fi; }

# Install a file; a file that must not be replaced (configuration) is kept if it exists. The
# owner is set in the target, whose elsd group is not the host's under --root.
put() { # mode owner:group source destination [keep]
    if [ "${5:-}" = keep ] && [ -e "$(target "$4")" ]; then
        step "keeping the existing $4 (the shipped version is in $venv/share/elsd/)"
        return 0
    fi
    run install -D -m "$1" "$3" "$(target "$4")"
    [ "$2" = root:root ] || in_target chown "$2" "$4"
}
# The emulator bench binds to vcan0: the same files with the interface name replaced.
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
to_vcan0() { # file -> path of a copy with can0 replaced by vcan0
    sed -e 's/\bcan0\b/vcan0/g' "$1" > "$scratch/$(basename "$1")"
    printf '%s\n' "$scratch/$(basename "$1")"
}
has_entry() { grep -q "^$2:" "$(target "/etc/$1")" 2>/dev/null; }

# --- users and groups ---------------------------------------------------------------------
# elsd: the daemon's user and group; operators join group elsd to reach the control socket
# and read run outputs. realtime: members get rtprio/memlock (limits.d) for interactive runs.
for group in elsd realtime; do
    if has_entry group "$group"; then
        step "group $group exists"
    else
        in_target groupadd --system "$group"
    fi
done
if has_entry passwd elsd; then
    step "user elsd exists"
else
    in_target useradd --system --gid elsd --home-dir /var/lib/elsd --no-create-home \
        --shell /usr/sbin/nologin --comment "ELS control daemon" elsd
fi

# --- the package --------------------------------------------------------------------------
pip_src=$src
if [ "$root" != / ]; then
    # pip runs inside the target, which does not see this checkout: copy in what it builds
    # from (not the VCS, the tests or caches).
    stage=/var/tmp/elsd-install
    run rm -rf "$(target "$stage")"
    run mkdir -p "$(target "$stage")"
    if [ -d "$src" ]; then
        if [ "$dry_run" = yes ]; then
            echo "would copy: $src (without .git, tests, caches) to $(target "$stage")/src"
        else
            mkdir "$(target "$stage")/src"
            tar -C "$src" --exclude-vcs --exclude=./tests --exclude=__pycache__ --exclude='*.egg-info' \
                -cf - . | tar -C "$(target "$stage")/src" -xf - || die "cannot copy $src into $root"
        fi
        pip_src=$stage/src
    else
        run cp "$src" "$(target "$stage")/"
        pip_src=$stage/$(basename "$src")
    fi
fi
# The system's Python, not one under /home or /root: elsd.service has ProtectHome=yes, and a
# venv runs its base interpreter.
python=/usr/bin/python3
if [ "$dry_run" = no ]; then
    in_target "$python" -c 'import sys, venv, ensurepip; assert sys.version_info >= (3, 11)' ||
        die "$python must be Python >= 3.11 with venv (Debian: apt-get install python3-venv)"
fi
step "installing $src into the venv $venv"
in_target "$python" -m venv "$venv"
in_target "$venv/bin/pip" install --upgrade --quiet "$pip_src"
[ "$root" = / ] || run rm -rf "$(target "$stage")"

# --- configuration --------------------------------------------------------------------------
# Shipped examples, always current; /etc/elsd/*.yaml is the operator's and is never replaced.
for file in bench-can0.yaml emulator-vcan0.yaml README.md; do
    put 0644 root:root "$here/$file" "$venv/share/elsd/$file"
done
# `elsd ctl` for operators, on the usual PATH.
run mkdir -p "$(target /usr/local/bin)"
run ln -sfn "$venv/bin/elsd" "$(target /usr/local/bin/elsd)"
run install -d -m 0750 "$(target "$etc")"
in_target chown root:elsd "$etc"
if [ "$emulator" = yes ]; then
    put 0640 root:elsd "$(to_vcan0 "$here/bench-can0.yaml")" "$etc/elsd.yaml" keep
    put 0640 root:elsd "$here/emulator-vcan0.yaml" "$etc/emulator.yaml" keep
else
    put 0640 root:elsd "$here/bench-can0.yaml" "$etc/elsd.yaml" keep
fi

# The configuration the units will run with must load with the version just installed (a kept
# one may predate it) and name the interface elsd.service is bound to.
iface=can0
[ "$emulator" = no ] || iface=vcan0
check_config() { # loader-module file [interface]
    local snippet='
import sys
from importlib import import_module
try:
    config = import_module(sys.argv[1]).load_config(sys.argv[2])
except ValueError as exc:           # ConfigError: names the file and the field
    sys.exit(str(exc))
channel = config.bus.channel if hasattr(config.bus, "channel") else config.bus["channel"]
if len(sys.argv) > 3 and channel != sys.argv[3]:
    sys.exit(f"{sys.argv[2]}: bus.channel is {channel!r}, but the unit is bound to {sys.argv[3]}")
'
    if [ "$dry_run" = yes ]; then
        echo "would check: $2 loads with $1.load_config${3:+ and names $3}"
    elif [ "$root" = / ]; then
        "$venv/bin/python" -c "$snippet" "$@" || die "fix $2 (the shipped example: $venv/share/elsd/)"
    else
        chroot "$root" "$venv/bin/python" -c "$snippet" "$@" || die "fix $root$2 (the shipped example: $venv/share/elsd/)"
    fi
}
check_config elsd.daemon.config "$etc/elsd.yaml" "$iface"
[ "$emulator" = no ] || check_config plant_emulator.config "$etc/emulator.yaml" "$iface"

# --- numba kernels --------------------------------------------------------------------------
# Compiled now, as the units' user into the units' cache (XDG_CACHE_HOME=/var/cache/elsd): the
# first start after an install or update answers on the bus at once instead of compiling.
step "compiling the numba kernels into /var/cache/elsd"
run install -d -m 0750 "$(target /var/cache/elsd)"
in_target chown elsd:elsd /var/cache/elsd
in_target runuser -u elsd -- env XDG_CACHE_HOME=/var/cache/elsd "$venv/bin/python" -m elsd.precompile

# --- systemd, limits, network ---------------------------------------------------------------
if [ "$emulator" = yes ]; then
    put 0644 root:root "$(to_vcan0 "$here/systemd/elsd.service")" /etc/systemd/system/elsd.service
    put 0644 root:root "$here/systemd/plant-emulator.service" /etc/systemd/system/plant-emulator.service
    put 0644 root:root "$here/systemd-networkd/80-vcan0.netdev" /etc/systemd/network/80-vcan0.netdev
    put 0644 root:root "$here/systemd-networkd/80-vcan0.network" /etc/systemd/network/80-vcan0.network
else
    put 0644 root:root "$here/systemd/elsd.service" /etc/systemd/system/elsd.service
fi
put 0644 root:root "$here/systemd-networkd/80-can0.network" /etc/systemd/network/80-can0.network
put 0644 root:root "$here/limits.d/99-elsd-realtime.conf" /etc/security/limits.d/99-elsd-realtime.conf

units=(elsd.service)
[ "$emulator" = no ] || units=(plant-emulator.service elsd.service)
if [ "$root" != / ]; then
    [ "$enable" = no ] || run systemctl --root="$root" enable systemd-networkd.service "${units[@]}"
elif [ -d /run/systemd/system ] || [ "$dry_run" = yes ]; then
    run systemctl daemon-reload
    if [ "$enable" = yes ]; then
        run systemctl enable --now systemd-networkd.service
        run networkctl reload
        run systemctl enable --now "${units[@]}"
    fi
else
    step "systemd is not running here: no daemon-reload$([ "$enable" = no ] || echo ", nothing enabled")"
fi

if [ "$enable" = no ]; then
    step "done; nothing enabled or started. Next (deploy/README.md, first power-up):"
    step "  systemctl enable --now systemd-networkd && networkctl reload"
    step "  systemctl start ${units[*]}    # IDLE, drive disabled"
    step "  usermod -a -G elsd,realtime OPERATOR    # the control socket, and real-time limits"
else
    step "done; ${units[*]} enabled and started (IDLE, drive disabled)"
fi
