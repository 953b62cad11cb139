#!/usr/bin/env bash
# Run the tests marked `socketcan` on a real SocketCAN vcan interface inside a QEMU
# guest: this machine's kernel has no CAN, the Debian PREEMPT_RT kernel booted under
# TCG has. The guest chroots into the host's root (shared read-only over 9p), so it
# runs the host's own Python, packages and checkout at the same paths. The harness
# (kernel, initramfs, boot) is tests/vm/qemu.sh, shared with run_deploy_check.sh.
#
# Usage: tests/vm/run_vcan_tests.sh [PYTEST_ARGS...]
# Exit code: pytest's own (0 passed, 1 failed, 5 no tests, ...); 77 when the VM's
# prerequisites cannot be had (skip); 124 on timeout; 125 when the VM produced no
# result; 64 on bad settings. See tests/vm/README.md for the environment variables.
set -euo pipefail

vm_name=run_vcan_tests
timeout_s=${ELS_VM_TIMEOUT:-1200}
channel=${ELS_SOCKETCAN_CHANNEL:-vcan0}
# What the guest needs: virtio PCI, 9p over virtio, CAN raw sockets, vcan.
modules="virtio_pci 9pnet_virtio 9p can-raw vcan"
source "$(dirname "${BASH_SOURCE[0]}")/qemu.sh"
out=${ELS_VM_OUT:-$vm_here/out}
vm_setup

apt_install qemu-system-x86 qemu-system-x86_64 || skip "qemu-system-x86_64 is not installed and apt-get cannot install qemu-system-x86"
apt_install can-utils candump || skip "can-utils (candump, cansend) is not installed and apt-get cannot install it"
vm_kernel
vm_busybox
vm_initramfs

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

vm_boot 1024 live \
    "console=ttyS0 quiet panic=-1 edd=off tsc=reliable ${ELS_VM_APPEND:+$ELS_VM_APPEND }els_job=tests els_repo=$repo els_out=$out els_can=$channel" \
    -fsdev local,id=repo,path="$repo",security_model=none,readonly=on,multidevs=remap \
    -device virtio-9p-pci,fsdev=repo,mount_tag=repo \
    -fsdev local,id=out,path="$out",security_model=none \
    -device virtio-9p-pci,fsdev=out,mount_tag=out
log "guest job exited with $vm_rc; log $out/guest.log, junit $out/junit.xml, artifacts $out/artifacts/"
exit "$vm_rc"
