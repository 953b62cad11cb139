#!/bin/bash
# Install and run the bench deployment for real, under systemd, in a QEMU guest: the Debian
# PREEMPT_RT kernel, the host's root as a writable overlay, udev and systemd-networkd, two
# emulated SJA1000 CAN controllers (QEMU's kvaser_pci) on one virtual bus as can0 and can1,
# and vcan. deploy/vm/check.sh, run in the guest by systemd, installs with deploy/install.sh
# and checks what tests/system/test_deploy.py cannot outside systemd: the hardening leaves SCHED_FIFO,
# mlockall and SocketCAN working, networkd sets the bit rate, the socket's rights, SIGTERM,
# SIGHUP, restart after a crash, BindsTo on the CAN device.
#
# Usage: deploy/vm/run.sh          (as root; 10..20 minutes: the guest runs under TCG)
# Exit status: check.sh's (0 all checks passed, 1 some failed); 77 the VM's prerequisites
# are missing (skip); 124 timeout; 125 the VM left no result.
# Environment: ELSD_VM_CACHE (default deploy/vm/cache), ELSD_VM_OUT (default deploy/vm/out),
# ELSD_VM_TIMEOUT (s, default 2400).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cache=${ELSD_VM_CACHE:-$here/cache}
out=${ELSD_VM_OUT:-$here/out}
timeout_s=${ELSD_VM_TIMEOUT:-2400}
# The guest's modules; their dependencies are read from the modules themselves.
modules="virtio_pci 9pnet_virtio 9p overlay can-raw vcan kvaser_pci"

log() { echo "deploy/vm/run.sh: $*" >&2; }
skip() { log "SKIP: $*"; exit 77; }

[ "$(id -u)" = 0 ] || skip "needs root (apt-get download, 9p passthrough of the host's root)"
[ "$(uname -m)" = x86_64 ] || skip "needs an x86_64 host"
command -v qemu-system-x86_64 >/dev/null || skip "qemu-system-x86_64 not installed (apt-get install qemu-system-x86)"
qemu-system-x86_64 -device help 2>/dev/null | grep -q '"kvaser_pci"' || skip "this QEMU has no kvaser_pci CAN controller"
[ -x /usr/bin/python3 ] || skip "no /usr/bin/python3 (install.sh builds the venv with it)"
command -v dpkg-deb >/dev/null || skip "no dpkg-deb (a Debian host is needed)"
mkdir -p "$cache" "$out"
cache=$(cd "$cache" && pwd)
out=$(cd "$out" && pwd)
case "$repo$out" in *[!A-Za-z0-9._/+-]*) skip "paths '$repo', '$out' must be plain (letters, digits, ._/+-)" ;; esac
exec 9>"$cache/.lock"
flock 9

apt_updated=
fetch() { # package: $deb is its .deb in the cache, downloaded once
    deb=$(ls "$cache/$1"_*.deb 2>/dev/null | head -n1 || true)
    [ -n "$deb" ] && return 0
    if [ -z "$apt_updated" ]; then
        apt-get update >"$cache/apt.log" 2>&1 || return 1
        apt_updated=1
    fi
    rm -rf "$cache/download" && mkdir "$cache/download"
    (cd "$cache/download" && apt-get download -o APT::Sandbox::User=root "$2" >>"$cache/apt.log" 2>&1) || return 1
    mv "$cache/download/"*.deb "$cache/"
    deb=$(ls "$cache/$1"_*.deb | head -n1)
}

# --- kernel and modules -------------------------------------------------------------------
kdir=$cache/kernel
if [ ! -f "$kdir/modules.order" ]; then
    pkg=$(apt-cache search --names-only '^linux-image-[0-9.]+-[0-9]+-rt-amd64-unsigned$' 2>/dev/null |
        awk '{print $1}' | sort -V | tail -n1)
    [ -n "$pkg" ] || skip "no Debian PREEMPT_RT kernel package in the apt archive"
    fetch "$pkg" "$pkg" || skip "cannot download $pkg"
    rm -rf "$kdir" "$kdir.tmp" && mkdir -p "$kdir.tmp/modules"
    dpkg-deb -x "$deb" "$kdir.tmp/root"
    cp "$kdir.tmp"/root/boot/vmlinuz-* "$kdir.tmp/vmlinuz"
    declare -A ko_path=() placed=()
    order=()
    while IFS= read -r ko; do name=$(basename "$ko" .ko); ko_path[${name//-/_}]=$ko; done \
        < <(find "$kdir.tmp/root/lib/modules" -name '*.ko')
    place() { # a module after its dependencies; a missing one is built in
        local key=${1//-/_} dep
        [ -z "${placed[$key]:-}" ] || return 0
        placed[$key]=1
        [ -n "${ko_path[$key]:-}" ] || return 0
        for dep in $(tr '\0' '\n' < "${ko_path[$key]}" | sed -n 's/^depends=//p' | tr ',' ' '); do place "$dep"; done
        cp "${ko_path[$key]}" "$kdir.tmp/modules/"
        order+=("$(basename "${ko_path[$key]}" .ko)")
    }
    for name in $modules; do place "$name"; done
    printf '%s\n' "${order[@]}" > "$kdir.tmp/modules.order"
    rm -rf "$kdir.tmp/root"
    mv "$kdir.tmp" "$kdir"
fi

# --- busybox, udev (the version of the host's systemd), wheels ---------------------------
if [ ! -x "$cache/busybox/bin/busybox" ]; then
    fetch busybox-static busybox-static || skip "cannot download busybox-static"
    rm -rf "$cache/busybox" && dpkg-deb -x "$deb" "$cache/busybox"
fi
systemd_version=$(dpkg-query -W -f='${Version}' systemd 2>/dev/null) || skip "systemd is not installed on the host"
if [ ! -x "$cache/udev-root/usr/bin/udevadm" ] && [ ! -x "$cache/udev-root/bin/udevadm" ]; then
    fetch udev "udev=$systemd_version" || skip "cannot download udev $systemd_version"
    rm -rf "$cache/udev-root" && dpkg-deb -x "$deb" "$cache/udev-root"
    # The package's /lib, /bin, /sbin are symlinks into /usr on the host (merged /usr).
    for dir in lib bin sbin; do
        [ -d "$cache/udev-root/$dir" ] || continue
        mkdir -p "$cache/udev-root/usr/$dir"
        cp -a "$cache/udev-root/$dir/." "$cache/udev-root/usr/$dir/"
        rm -rf "${cache:?}/udev-root/$dir"
    done
fi
# What install.sh's pip needs offline (PIP_NO_INDEX): every dependency, and the build backend.
if [ ! -f "$cache/wheels/.complete" ]; then
    log "downloading the wheels the package needs"
    /usr/bin/python3 -m pip download --quiet --dest "$cache/wheels" "$repo" setuptools wheel \
        2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2) ||
        skip "pip download of the dependencies failed"
    touch "$cache/wheels/.complete"
fi

# --- the checkout, frozen -------------------------------------------------------------------
# The guest installs from a copy taken now: the checkout may be edited while the guest's pip
# reads it for minutes (a file caught mid-write once installed as zeros).
rm -f "$out"/{exit-code,check.log,journal.txt,console.log}
snapshot=$out/src
rm -rf "$snapshot" && mkdir -p "$snapshot"
tar -C "$repo" --exclude-vcs --exclude=__pycache__ --exclude='*.egg-info' --exclude=./runs \
    --exclude=./tests/vm/cache --exclude='./tests/vm/out*' --exclude=./deploy/vm/cache --exclude=./deploy/vm/out \
    -cf - . | tar -C "$snapshot" -xf -

# --- initramfs ------------------------------------------------------------------------------
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage"/{bin,dev,proc,sys,etc,lib/modules}
cp "$cache/busybox/bin/busybox" "$stage/bin/"
install -m 755 "$here/init.sh" "$stage/init"
cp "$kdir"/modules/*.ko "$stage/lib/modules/"
cp "$kdir/modules.order" "$stage/etc/deploy-vm-modules"
(cd "$stage" && find . | "$cache/busybox/bin/busybox" cpio -o -H newc -R 0:0 2>/dev/null) | gzip -1 > "$cache/initramfs.cpio.gz"

# --- boot -----------------------------------------------------------------------------------
log "booting (TCG, timeout ${timeout_s}s); console in $out/console.log"
set +e
timeout --foreground -k 10 "$timeout_s" qemu-system-x86_64 \
    -machine accel=tcg -cpu max -m 6144 -smp 2 -nographic -no-reboot -nic none \
    -kernel "$kdir/vmlinuz" -initrd "$cache/initramfs.cpio.gz" \
    -append "console=ttyS0 panic=-1 edd=off systemd.show_status=0 elsd_repo=$snapshot elsd_out=$out" \
    -fsdev local,id=host,path=/,security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=host,mount_tag=host \
    -fsdev local,id=out,path="$out",security_model=none \
    -device virtio-9p-pci,fsdev=out,mount_tag=out \
    -fsdev local,id=vmcache,path="$cache",security_model=none,readonly=on \
    -device virtio-9p-pci,fsdev=vmcache,mount_tag=vmcache \
    -object can-bus,id=canbus0 \
    -device kvaser_pci,canbus=canbus0 -device kvaser_pci,canbus=canbus0 \
    </dev/null > "$out/console.log" 2>&1
qemu_rc=$?
set -e
[ "$qemu_rc" != 124 ] && [ "$qemu_rc" != 137 ] || { log "FAIL: no result within ${timeout_s}s"; exit 124; }
rc=$(cat "$out/exit-code" 2>/dev/null || true)
case "$rc" in '' | *[!0-9]*) log "FAIL: the VM left no result (qemu exit $qemu_rc); see $out/console.log"; exit 125 ;; esac
cat "$out/check.log"
log "check.sh exited with $rc; $out/check.log, $out/journal.txt"
exit "$rc"
