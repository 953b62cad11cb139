# The QEMU harness both guests use, sourced by tests/vm/run_vcan_tests.sh (the socketcan tests)
# and tests/vm/run_deploy_check.sh (the bench deployment under systemd): settings, apt, the
# Debian PREEMPT_RT kernel with the modules a guest loads, busybox, the initramfs around
# tests/vm/init.sh, and the boot under TCG with its result. The caller sets `vm_name` (for the
# log), `modules` and `timeout_s` before sourcing; it gets `repo`, `cache`, `out`, and after
# vm_kernel, `kdir`.
#
# Exit codes a caller inherits: 64 bad settings, 77 a prerequisite cannot be had (skip), 124 the
# VM did not finish in time, 125 it left no exit code in $out/exit-code.

vm_here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$vm_here/../.." && pwd)
cache=${ELS_VM_CACHE:-$vm_here/cache}
kernel_pkg=${ELS_VM_KERNEL_PKG:-linux-image-6.1.0-50-rt-amd64-unsigned}

log() { echo "$vm_name: $*" >&2; }
skip() { log "SKIP: $*"; exit 77; }
die() { log "ERROR: $*"; exit 64; }

# vm_setup: the checks every guest needs, the cache and results dirs, one run per cache at a time.
vm_setup() {
    [ "$(id -u)" = 0 ] || skip "needs root (apt-get, and 9p passthrough of the host's root)"
    [ "$(uname -m)" = x86_64 ] || skip "needs an x86_64 host (the guest kernel is Debian's amd64 one)"
    # These paths go on the kernel command line or are hidden by the guest's own
    # mounts, so keep them plain and out of the way.
    mkdir -p "$cache" "$out"
    cache=$(cd "$cache" && pwd)
    out=$(cd "$out" && pwd)
    local path
    for path in "$repo" "$out"; do
        case "$path" in
            *[!A-Za-z0-9._/+-]*) die "path '$path' has characters the VM cannot pass on (use letters, digits, ._/+-)" ;;
            /run | /run/* | /proc/* | /sys/* | /dev/*) die "path '$path' is hidden inside the VM by its own /run, /proc, /sys or /dev" ;;
        esac
    done
    case "$timeout_s" in '' | *[!0-9]*) die "ELS_VM_TIMEOUT='$timeout_s' is not a whole number of seconds" ;; esac
    # One run at a time per cache: the initramfs and the kernel are shared, and each guest
    # takes both cores.
    exec 9>"$cache/.lock"
    flock 9
}

# --- apt --------------------------------------------------------------------------------------

# apt's chatter goes to a log, shown only when apt fails.
quiet_apt() {
    "$@" >>"$cache/apt.log" 2>&1 && return 0
    tail -n 20 "$cache/apt.log" >&2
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

apt_download() { # package [apt-spec, e.g. udev=252.36-1]: sets $deb to its .deb in the cache, downloading it once
    deb=$(ls "$cache/$1"_*.deb 2>/dev/null | head -n1 || true)
    [ -n "$deb" ] && return 0
    apt_update || return 1
    log "downloading ${2:-$1}"
    # Into a side dir first, so that an interrupted download is not taken for a .deb.
    rm -rf "$cache/download" && mkdir "$cache/download"
    (cd "$cache/download" && quiet_apt apt-get download -o APT::Sandbox::User=root "${2:-$1}") || return 1
    mv "$cache/download/$1"_*.deb "$cache/"
    deb=$(ls "$cache/$1"_*.deb | head -n1)
}

# --- kernel and busybox -----------------------------------------------------------------------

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

# vm_kernel: $kdir holds the kernel image and $modules with their dependencies in load order
# (read from each module's depends=: the order differs between kernel builds). Only those are
# kept: the package unpacks to 400 MB. One dir per package and module set.
vm_kernel() {
    kdir="$cache/kernel-$kernel_pkg-$(echo "$modules" | md5sum | cut -c1-8)"
    [ -f "$kdir/modules.order" ] && return 0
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
    local ko name
    while IFS= read -r ko; do
        name=$(basename "$ko" .ko)
        ko_path[${name//-/_}]=$ko
    done < <(find "$kdir.tmp/root/lib/modules" -name '*.ko')
    for name in $modules; do place_module "$name"; done
    printf '%s\n' "${load_order[@]}" > "$kdir.tmp/modules.order"
    rm -rf "$kdir.tmp/root"
    basename "$deb" > "$kdir.tmp/package"
    mv "$kdir.tmp" "$kdir"
}

vm_busybox() { # $cache/busybox/bin/busybox
    local bbdir="$cache/busybox"
    [ -x "$bbdir/bin/busybox" ] && return 0
    apt_download busybox-static || skip "cannot download busybox-static"
    rm -rf "$bbdir" "$bbdir.tmp"
    dpkg-deb -x "$deb" "$bbdir.tmp"
    mv "$bbdir.tmp" "$bbdir"
}

# --- initramfs and boot -----------------------------------------------------------------------

# vm_initramfs: $initrd = busybox, tests/vm/init.sh as /init, the modules in load order.
# Rebuilt on every run (well under a second).
vm_initramfs() {
    initrd="$cache/initramfs.cpio.gz"
    vm_stage=$(mktemp -d)
    trap 'rm -rf "$vm_stage"' EXIT
    mkdir -p "$vm_stage"/{bin,dev,proc,sys,etc,lib/modules}
    cp "$cache/busybox/bin/busybox" "$vm_stage/bin/"
    install -m 755 "$vm_here/init.sh" "$vm_stage/init"
    cp "$kdir"/modules/*.ko "$vm_stage/lib/modules/"
    cp "$kdir/modules.order" "$vm_stage/etc/els-modules"
    (cd "$vm_stage" && find . | "$cache/busybox/bin/busybox" cpio -o -H newc -R 0:0 2>/dev/null) | gzip -1 > "$initrd"
}

# vm_boot MEMORY_MB CONSOLE APPEND [QEMU_ARGS...]: boot the kernel and $initrd under TCG (KVM
# hangs at boot on these machines; -nic none: the guest needs no network, and this workplace
# allows none but loopback) with the host's root shared read-only as 9p tag `host`, the guest
# kernel command line APPEND, QEMU_ARGS for the guest's other shares and devices. The console
# goes to $out/console.log, and with CONSOLE=live to the terminal as it comes. Sets $vm_rc to
# the exit code the guest wrote into $out/exit-code; exits 124 or 125 when there is none.
vm_boot() {
    local memory=$1 console=$2 append=$3 qemu_rc
    shift 3
    local qemu=(timeout --foreground -k 10 "$timeout_s" qemu-system-x86_64
        -machine accel=tcg -cpu max -m "$memory" -smp 2
        -nographic -no-reboot -nic none
        -kernel "$kdir/vmlinuz" -initrd "$initrd" -append "$append"
        -fsdev local,id=host,path=/,security_model=none,readonly=on,multidevs=remap
        -device virtio-9p-pci,fsdev=host,mount_tag=host
        "$@")
    log "booting the VM (TCG; timeout ${timeout_s}s); console in $out/console.log"
    set +e
    if [ "$console" = live ]; then
        "${qemu[@]}" </dev/null 2>&1 | sed -u -e 's/\r$//' -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc/\n/g' |
            tee "$out/console.log"
        qemu_rc=${PIPESTATUS[0]}
    else
        "${qemu[@]}" </dev/null > "$out/console.log" 2>&1
        qemu_rc=$?
    fi
    set -e
    if [ "$qemu_rc" = 124 ] || [ "$qemu_rc" = 137 ]; then
        log "FAIL: the VM did not finish within ${timeout_s}s (ELS_VM_TIMEOUT)"
        exit 124
    fi
    vm_rc=$(cat "$out/exit-code" 2>/dev/null || true)
    case "$vm_rc" in
        '' | *[!0-9]*)
            log "FAIL: the VM left no exit code in $out/exit-code (qemu exited with $qemu_rc); console: $out/console.log"
            exit 125 ;;
    esac
}
