#!/bin/bash
# Install and run the bench deployment for real, under systemd, in a QEMU guest: the Debian
# PREEMPT_RT kernel, the host's root as a writable overlay, udev and systemd-networkd, two
# emulated SJA1000 CAN controllers (QEMU's kvaser_pci) on one virtual bus as can0 and can1,
# and vcan. tests/vm/deploy_check.sh, run in the guest by systemd, installs with
# deploy/install.sh and checks what tests/system/test_deploy.py cannot outside systemd: the
# hardening leaves SCHED_FIFO, mlockall and SocketCAN working, networkd sets the bit rate, the
# socket's rights, SIGTERM, SIGHUP, restart after a crash, BindsTo on the CAN device. The
# harness (kernel, initramfs, boot) is tests/vm/qemu.sh, shared with run_vcan_tests.sh.
#
# Usage: tests/vm/run_deploy_check.sh          (as root; 20..30 minutes: the guest runs under TCG)
# Exit status: deploy_check.sh's (0 all checks passed, 1 some failed); 77 the VM's prerequisites
# are missing (skip); 124 timeout; 125 the VM left no result; 64 bad settings.
# Environment: ELS_VM_CACHE (default tests/vm/cache), ELS_VM_DEPLOY_OUT (default
# tests/vm/out-deploy), ELS_VM_TIMEOUT (s, default 2400), ELS_VM_KERNEL_PKG (tests/vm/README.md).
set -euo pipefail

vm_name=run_deploy_check
timeout_s=${ELS_VM_TIMEOUT:-2400}
# The guest's modules; their dependencies are read from the modules themselves.
modules="virtio_pci 9pnet_virtio 9p overlay can-raw vcan kvaser_pci"
source "$(dirname "${BASH_SOURCE[0]}")/qemu.sh"
out=${ELS_VM_DEPLOY_OUT:-$vm_here/out-deploy}
vm_setup

command -v qemu-system-x86_64 >/dev/null || skip "qemu-system-x86_64 not installed (apt-get install qemu-system-x86)"
qemu-system-x86_64 -device help 2>/dev/null | grep -q '"kvaser_pci"' || skip "this QEMU has no kvaser_pci CAN controller"
[ -x /usr/bin/python3 ] || skip "no /usr/bin/python3 (install.sh builds the venv with it)"
command -v dpkg-deb >/dev/null || skip "no dpkg-deb (a Debian host is needed)"
vm_kernel
vm_busybox

# --- udev (the version of the host's systemd), wheels -----------------------------------------
systemd_version=$(dpkg-query -W -f='${Version}' systemd 2>/dev/null) || skip "systemd is not installed on the host"
if [ ! -x "$cache/udev-root/usr/bin/udevadm" ] && [ ! -x "$cache/udev-root/bin/udevadm" ]; then
    apt_download udev "udev=$systemd_version" || skip "cannot download udev $systemd_version"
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
    --exclude=./tests/vm/cache --exclude='./tests/vm/out*' \
    -cf - . | tar -C "$snapshot" -xf -

vm_initramfs

# --- boot -----------------------------------------------------------------------------------
vm_boot 6144 file \
    "console=ttyS0 panic=-1 edd=off systemd.show_status=0 els_job=deploy-check els_repo=$snapshot els_out=$out" \
    -fsdev local,id=out,path="$out",security_model=none \
    -device virtio-9p-pci,fsdev=out,mount_tag=out \
    -fsdev local,id=vmcache,path="$cache",security_model=none,readonly=on \
    -device virtio-9p-pci,fsdev=vmcache,mount_tag=vmcache \
    -object can-bus,id=canbus0 \
    -device kvaser_pci,canbus=canbus0 -device kvaser_pci,canbus=canbus0
cat "$out/check.log"
log "deploy_check.sh exited with $vm_rc; $out/check.log, $out/journal.txt"
exit "$vm_rc"
