#!/usr/bin/env bash
# Run the tests marked `socketcan` on a real SocketCAN vcan interface inside a QEMU
# guest: this machine's kernel has no CAN, the Debian PREEMPT_RT kernel booted under
# TCG has. The guest chroots into the host's root (shared read-only over 9p), so it
# runs the host's own Python, packages and checkout at the same paths.
#
# Usage: tests/vm/run_vcan_tests.sh [PYTEST_ARGS...]
# Exit code: pytest's own (0 passed, 1 failed, 5 no tests, ...); 77 when the VM's
# prerequisites cannot be had (skip); 124 on timeout; 125 when the VM produced no
# result; 64 on bad settings. See tests/vm/README.md for the environment variables.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cache=${ELS_VM_CACHE:-$here/cache}
out=${ELS_VM_OUT:-$here/out}
timeout_s=${ELS_VM_TIMEOUT:-1200}
kernel_pkg=${ELS_VM_KERNEL_PKG:-linux-image-6.1.0-50-rt-amd64-unsigned}
channel=${ELS_SOCKETCAN_CHANNEL:-vcan0}
# What the guest needs: virtio PCI, 9p over virtio, CAN raw sockets, vcan. Their
# dependencies (and so the load order, which differs between kernel builds) are
# read from the modules themselves.
modules="virtio_pci 9pnet_virtio 9p can-raw vcan"

log() { echo "run_vcan_tests: $*" >&2; }
skip() { log "SKIP: $*"; exit 77; }
die() { log "ERROR: $*"; exit 64; }

[ "$(id -u)" = 0 ] || skip "needs root (apt-get, and 9p passthrough of the host's root)"
[ "$(uname -m)" = x86_64 ] || skip "needs an x86_64 host (the guest kernel is Debian's amd64 one)"

# These paths go on the kernel command line or are hidden by the guest's own
# mounts, so keep them plain and out of the way.
mkdir -p "$cache" "$out"
cache=$(cd "$cache" && pwd)
out=$(cd "$out" && pwd)
for path in "$repo" "$out"; do
    case "$path" in
        *[!A-Za-z0-9._/+-]*) die "path '$path' has characters the VM cannot pass on (use letters, digits, ._/+-)" ;;
        /run | /run/* | /proc/* | /sys/* | /dev/*) die "path '$path' is hidden inside the VM by its own /run, /proc, /sys or /dev" ;;
    esac
done
case "$timeout_s" in '' | *[!0-9]*) die "ELS_VM_TIMEOUT='$timeout_s' is not a whole number of seconds" ;; esac

# One run at a time per cache: the initramfs and the results dir are shared.
exec 9>"$cache/.lock"
flock 9

# --- tools ------------------------------------------------------------------

# apt's chatter goes to a log, shown only when apt fails.
apt_log="$cache/apt.log"
quiet_apt() {
    "$@" >>"$apt_log" 2>&1 && return 0
    tail -n 20 "$apt_log" >&2
    return 1
}
apt_updated=
apt_update() {
    [ -n "$apt_updated" ] && return 0
    log "apt-get update"
    quiet_apt apt-get update && apt_updated=1
}

apt_install() { # package command-it-provides
    command -v "$2" >/dev/null && return 0
    log "installing $1"
    apt_update || return 1
    DEBIAN_FRONTEND=noninteractive quiet_apt apt-get install -y --no-install-recommends "$1" || return 1
    command -v "$2" >/dev/null
}

apt_install qemu-system-x86 qemu-system-x86_64 || skip "qemu-system-x86_64 is not installed and apt-get cannot install qemu-system-x86"
apt_install can-utils candump || skip "can-utils (candump, cansend) is not installed and apt-get cannot install it"

apt_download() { # package: sets $deb to its .deb in the cache, downloading it once
    deb=$(ls "$cache/$1"_*.deb 2>/dev/null | head -n1 || true)
    [ -n "$deb" ] && return 0
    apt_update || return 1
    log "downloading $1"
    # Into a side dir first, so that an interrupted download is not taken for a .deb.
    rm -rf "$cache/download" && mkdir "$cache/download"
    (cd "$cache/download" && quiet_apt apt-get download -o APT::Sandbox::User=root "$1") || return 1
    mv "$cache/download/$1"_*.deb "$cache/"
    deb=$(ls "$cache/$1"_*.deb | head -n1)
}

# Debian drops an old kernel ABI from the archive at a point release; an unset
# ELS_VM_KERNEL_PKG then falls back to the newest RT kernel it has.
resolve_kernel_pkg() {
    if [ -n "$(apt-cache policy "$kernel_pkg" 2>/dev/null | grep 'Candidate: [^(]')" ]; then
        echo "$kernel_pkg"
    elif [ -z "${ELS_VM_KERNEL_PKG:-}" ]; then
        apt-cache search --names-only '^linux-image-[0-9.]+-[0-9]+-rt-amd64-unsigned$' |
            awk '{print $1}' | sort -V | tail -n1
    fi
}

# Keep only the kernel image and the modules we load: the package unpacks to 400 MB.
kdir="$cache/kernel-$kernel_pkg"
declare -A ko_path=() placed=()
load_order=()
place_module() { # name: places its dependencies, then itself, in $kdir.tmp/modules
    local key=${1//-/_} ko dep
    [ -z "${placed[$key]:-}" ] || return 0
    placed[$key]=1
    ko=${ko_path[$key]:-}
    if [ -z "$ko" ]; then
        if grep -q "/$1\.ko\$" "$kdir.tmp"/root/lib/modules/*/modules.builtin; then
            log "$1 is built into $pkg"
        else
            log "WARNING: $pkg has no module $1, built in or not; the guest may fail"
        fi
        return 0
    fi
    for dep in $(tr '\0' '\n' < "$ko" | sed -n 's/^depends=//p' | tr ',' ' '); do
        place_module "$dep"
    done
    cp "$ko" "$kdir.tmp/modules/"
    load_order+=("$(basename "$ko" .ko)")
}
if [ ! -f "$kdir/modules.order" ]; then
    pkg=$kernel_pkg
    if ! ls "$cache/${pkg}"_*.deb >/dev/null 2>&1; then
        apt_update || skip "apt-get update failed, and $pkg is not in $cache"
        pkg=$(resolve_kernel_pkg)
        if [ -z "$pkg" ]; then
            [ -z "${ELS_VM_KERNEL_PKG:-}" ] || die "ELS_VM_KERNEL_PKG=$kernel_pkg is not in the apt archive"
            skip "neither $kernel_pkg nor any other RT kernel is in the apt archive"
        fi
        [ "$pkg" = "$kernel_pkg" ] || log "$kernel_pkg is gone from the archive; using $pkg"
    fi
    apt_download "$pkg" || skip "cannot download $pkg"
    rm -rf "$kdir" "$kdir.tmp"
    mkdir -p "$kdir.tmp/modules"
    dpkg-deb -x "$deb" "$kdir.tmp/root"
    cp "$kdir.tmp"/root/boot/vmlinuz-* "$kdir.tmp/vmlinuz"
    while IFS= read -r ko; do
        name=$(basename "$ko" .ko)
        ko_path[${name//-/_}]=$ko
    done < <(find "$kdir.tmp/root/lib/modules" -name '*.ko')
    for name in $modules; do place_module "$name"; done
    printf '%s\n' "${load_order[@]}" > "$kdir.tmp/modules.order"
    rm -rf "$kdir.tmp/root"
    basename "$deb" > "$kdir.tmp/package"
    mv "$kdir.tmp" "$kdir"
fi

bbdir="$cache/busybox"
if [ ! -x "$bbdir/bin/busybox" ]; then
    apt_download busybox-static || skip "cannot download busybox-static"
    rm -rf "$bbdir" "$bbdir.tmp"
    dpkg-deb -x "$deb" "$bbdir.tmp"
    mv "$bbdir.tmp" "$bbdir"
fi

# --- initramfs: busybox, our init, the modules in load order ----------------

initrd="$cache/initramfs.cpio.gz"
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage"/{bin,dev,proc,sys,etc,lib/modules}
cp "$bbdir/bin/busybox" "$stage/bin/"
install -m 755 "$here/init.sh" "$stage/init"
cp "$kdir"/modules/*.ko "$stage/lib/modules/"
cp "$kdir/modules.order" "$stage/etc/els-modules"
(cd "$stage" && find . | "$bbdir/bin/busybox" cpio -o -H newc -R 0:0 2>/dev/null) | gzip -1 > "$initrd"

# --- the job the guest runs in chroot /host ---------------------------------

python=${ELS_VM_PYTHON:-python3}
py=$("$python" -c 'import sys; print(sys.executable)') || die "cannot run $python (set ELS_VM_PYTHON)"
# exit status 1-3 just says the user site is disabled (e.g. in a venv); the path is printed
user_base=$("$py" -m site --user-base || true)

rm -rf "$out/artifacts" "$out/numba" "$out/tmp"
# numba compiles for the CPU it runs on and keys its cache on it; the guest's emulated CPU is not
# the host's, and compiling there takes minutes. So the host compiles every kernel for a generic
# x86-64 into the results dir (writable in the guest: numba wants to write beside its cache), and
# the guest loads them from there. Source paths and mtimes are the same on both sides of 9p.
log "compiling the numba kernels on the host for the guest (generic CPU)"
(cd "$repo" && NUMBA_CACHE_DIR="$out/numba" NUMBA_CPU_NAME=generic "$py" -m elsd.precompile) ||
    die "python -m elsd.precompile failed on the host"
rm -f "$out"/{job.sh,exit-code,guest.log,console.log,junit.xml}
{
    echo '#!/bin/bash'
    echo '# Written by tests/vm/run_vcan_tests.sh; the VM runs it in chroot /host.'
    # The host's root is read-only in the guest: everything that writes goes to the
    # guest's tmpfs on /run or to the results dir. HOME moves, so name the user site.
    echo 'export HOME=/run/els/home TMPDIR=/run/els/tmp XDG_CACHE_HOME=/run/els/cache'
    echo 'export MPLCONFIGDIR=/run/els/mpl HYPOTHESIS_STORAGE_DIRECTORY=/run/els/hypothesis'
    printf 'export NUMBA_CACHE_DIR=%q NUMBA_CPU_NAME=generic\n' "$out/numba"
    echo 'export PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 LANG=C.UTF-8'
    printf 'export PYTHONUSERBASE=%q\n' "$user_base"
    printf 'export PATH=%q\n' "$(dirname "$py"):$PATH"
    printf 'export ELS_SOCKETCAN_CHANNEL=%q ELS_SOCKETCAN_REQUIRED=1 ELS_TEST_ARTIFACTS=%q\n' \
        "$channel" "$out/artifacts"
    echo 'mkdir -p "$HOME" "$TMPDIR" "$XDG_CACHE_HOME" "$MPLCONFIGDIR" "$ELS_TEST_ARTIFACTS"'
    printf 'cd %q || exit 125\n' "$repo"
    if [ -n "${ELS_VM_CMD:-}" ]; then
        printf '%s\n' "$ELS_VM_CMD"
    else
        # Each test's folder (daemon and emulator logs, summary, CAN log) comes back to the
        # host as $out/tmp, where a failure can be read. It is made on the guest's tmpfs: the
        # daemon's control socket cannot be bound on 9p (ENXIO); tar leaves sockets out.
        # Not the `benchmark` variants: timing benchmarks belong on the host (README).
        printf '%q -m pytest -m %q -p no:cacheprovider --junitxml=%q --basetemp=/run/els/pytest' \
            "$py" "socketcan and not benchmark" "$out/junit.xml"
        [ $# -eq 0 ] || printf ' %q' "$@"
        echo
        echo 'rc=$?'
        printf 'tar -C /run/els -cf - pytest 2>/dev/null | tar -C %q -xf - && mv %q %q\n' \
            "$out" "$out/pytest" "$out/tmp"
        echo 'exit $rc'
    fi
} > "$out/job.sh"

# --- boot --------------------------------------------------------------------

log "booting the VM (TCG; timeout ${timeout_s}s); guest console follows"
set +e
# KVM hangs at boot on these machines: TCG. -nic none: the guest needs no network,
# and this workplace allows none but loopback.
timeout --foreground -k 10 "$timeout_s" qemu-system-x86_64 \
    -machine accel=tcg -cpu max -m 1024 -smp 2 \
    -nographic -no-reboot -nic none \
    -kernel "$kdir/vmlinuz" -initrd "$initrd" \
    -append "console=ttyS0 quiet panic=-1 edd=off tsc=reliable ${ELS_VM_APPEND:+$ELS_VM_APPEND }els_repo=$repo els_out=$out els_can=$channel" \
    -fsdev local,id=host,path=/,security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=host,mount_tag=host \
    -fsdev local,id=repo,path="$repo",security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=repo,mount_tag=repo \
    -fsdev local,id=out,path="$out",security_model=none \
    -device virtio-9p-pci,fsdev=out,mount_tag=out \
    </dev/null 2>&1 | sed -u -e 's/\r$//' -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc/\n/g' |
    tee "$out/console.log"
qemu_rc=${PIPESTATUS[0]}
set -e

if [ "$qemu_rc" = 124 ] || [ "$qemu_rc" = 137 ]; then
    log "FAIL: the VM did not finish within ${timeout_s}s (ELS_VM_TIMEOUT)"
    exit 124
fi
rc=$(cat "$out/exit-code" 2>/dev/null || true)
case "$rc" in
    '' | *[!0-9]*)
        log "FAIL: the VM left no exit code in $out/exit-code (qemu exited with $qemu_rc); console: $out/console.log"
        exit 125 ;;
esac
log "guest job exited with $rc; log $out/guest.log, junit $out/junit.xml, artifacts $out/artifacts/"
exit "$rc"
