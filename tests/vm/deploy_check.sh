#!/bin/bash
# Run by systemd in the guest of tests/vm/run_deploy_check.sh (as deploy-check.service): install
# the bench deployment with deploy/install.sh and check it under systemd, first as the hardware bench
# (elsd.service on can0, a real SJA1000 driver configured by networkd; the plant emulator on
# can1, the other end of the same bus), then as the bench without hardware (--emulator: vcan0,
# plant-emulator.service). Prints PASS/FAIL per check; exit 0 only if all passed.
#
# The guest runs about 10x slower than the host (TCG), so the daemon and the emulator run at
# 200 Hz here and the emulator in lock-step (set in /etc/elsd as an operator would); nothing
# else differs. Even so the emulated plant cannot keep real time here, and whether a test run
# reaches RUNNING is reported, not checked: what is checked is that frames flow both ways.
set -u

repo=${ELSD_VM_REPO:?}
failures=0
pass() { echo "PASS: $*"; }
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }
check() { local what=$1; shift; if "$@"; then pass "$what"; else fail "$what"; fi; }
note() { echo "---- $*"; }
# wait_for SECONDS COMMAND...: until COMMAND succeeds; false after SECONDS.
wait_for() {
    local deadline=$((SECONDS + $1)); shift
    until "$@"; do [ "$SECONDS" -lt "$deadline" ] || return 1; sleep 1; done
}
socket=/run/elsd/elsd.sock
ctl() { /opt/elsd/bin/elsd ctl --socket "$socket" "$@"; }
frames_received() { ctl status 2>/dev/null | /usr/bin/python3 -c 'import json, sys; print(json.load(sys.stdin)["frames"]["received"].get(sys.argv[1], 0))' "$1"; }
ctl_state() { ctl status 2>/dev/null | /usr/bin/python3 -c 'import json, sys; print(json.load(sys.stdin)["state"])'; }
is_state() { [ "$(ctl_state)" = "$1" ]; }
# A run ends in IDLE, or in FAULT with the drive disabled; either way the daemon is settled.
settled() { local state; state=$(ctl_state); [ "$state" = IDLE ] || [ "$state" = FAULT ]; }
stopped() { local state; state=$(systemctl is-active "$1"); [ "$state" = inactive ] || [ "$state" = failed ]; }
main_pid() { systemctl show -p MainPID --value "$1"; }
journal_of() { journalctl -b -u "$1" --no-pager -o cat; }
# The threads of every process of a unit under SCHED_FIFO, as "/proc/PID/task/TID/stat:priority"
# (stat fields 40 rt_priority, 41 policy).
fifo_threads() {
    local pid stat
    for pid in $(cat "/sys/fs/cgroup$(systemctl show -p ControlGroup --value "$1")/cgroup.procs"); do
        for stat in /proc/"$pid"/task/*/stat; do
            awk '{sub(/.*\) /, ""); if ($39 == 1) print FILENAME ":" $38}' "$stat" 2>/dev/null
        done
    done
}
to_200hz() { sed -i -e 's/^period_s: .*/period_s: 0.005/' -e 's/^mode: real-time/mode: lock-step/' "$1"; grep -q '^period_s: 0.005' "$1" || echo 'period_s: 0.005' >> "$1"; }
mode_of() { stat -c '%a %U:%G' "$1" 2>/dev/null; }

note "guest: $(uname -rv)"
note "CAN interfaces: $(ls /sys/class/net | tr '\n' ' ')"
check "udev runs (device units for network interfaces need it)" systemctl is-active --quiet systemd-udevd

# === the hardware bench: can0 ================================================================
note "install.sh (hardware bench)"
export PIP_NO_INDEX=1 PIP_FIND_LINKS=/vmcache/wheels
start=$SECONDS
check "install.sh succeeds" "$repo/deploy/install.sh"
note "install took $((SECONDS - start)) s"
check "install.sh enabled nothing" bash -c '! systemctl is-enabled --quiet elsd.service'
second=$("$repo/deploy/install.sh" 2>&1)
check "install.sh a second time keeps the configuration" grep -q 'keeping the existing /etc/elsd/elsd.yaml' <<< "$second"
check "/etc/elsd/elsd.yaml is root:elsd 640" [ "$(mode_of /etc/elsd/elsd.yaml)" = "640 root:elsd" ]
check "user elsd is a system user without a login shell" bash -c 'getent passwd elsd | grep -q ":/usr/sbin/nologin$"'
to_200hz /etc/elsd/elsd.yaml

systemctl enable --now systemd-networkd.service
networkctl reload
check "networkd brings can0 up (wait-online@can0 with RequiredForOnline=carrier)" \
    systemctl start systemd-networkd-wait-online@can0.service
details=$(ip -details link show can0)
echo "$details"
check "networkd set can0 to 1 Mbit/s" grep -q 'bitrate 1000000 ' <<< "$details"
check "networkd set bus-off restart to 100 ms" grep -q 'restart-ms 100' <<< "$details"

note "can1 (the emulated nodes' end of the bus) with can-up.sh on a real driver"
check "can-up.sh configures can1" "$repo/deploy/can-up.sh" can1 1000000
again=$("$repo/deploy/can-up.sh" can1 1000000)
check "can-up.sh is idempotent" grep -q 'already up' <<< "$again"
sed -e 's/channel: vcan0/channel: can1/' "$repo/deploy/emulator-vcan0.yaml" > /etc/elsd/emulator-can1.yaml
to_200hz /etc/elsd/emulator-can1.yaml
systemd-run --unit=emulator-can1 --uid=elsd --gid=elsd -p Environment=XDG_CACHE_HOME=/var/cache/elsd \
    -p CacheDirectory=elsd /opt/elsd/bin/plant-emulator --config /etc/elsd/emulator-can1.yaml

note "elsd.service on can0"
check "elsd.service starts" systemctl start elsd.service
# numba compiles the kernels at start-up (cached in /var/cache/elsd afterwards): minutes here.
check "the control socket appears" wait_for 600 test -S "$socket"
pid=$(main_pid elsd.service)
check "the daemon runs as user elsd" [ "$(ps -o user= -p "$pid")" = elsd ]
check "the daemon is IDLE after start" wait_for 30 is_state IDLE
fifo=$(fifo_threads elsd.service)
note "SCHED_FIFO threads: ${fifo:-none}"
only_the_loop_is_fifo_80() { [ "$(grep -c ':80$' <<< "$fifo")" = 1 ] && [ "$(grep -c . <<< "$fifo")" = 1 ]; }
check "one thread (the loop) runs under SCHED_FIFO 80; no other thread of the unit's processes does" only_the_loop_is_fifo_80
check "the daemon's memory is locked (mlockall)" bash -c "awk '/^VmLck:/ {exit !(\$2 > 0)}' /proc/$pid/status"
check "no real-time setting failed (journal)" bash -c "! journalctl -b -u elsd.service -o cat | grep 'real-time:'"
check "/run/elsd is elsd:elsd 750" [ "$(mode_of /run/elsd)" = "750 elsd:elsd" ]
note "control socket: $(mode_of "$socket")"
check "the control socket is 660 elsd:elsd" [ "$(mode_of "$socket")" = "660 elsd:elsd" ]
useradd --create-home --groups elsd operator
useradd --create-home visitor
check "an operator in group elsd can talk to the daemon" runuser -u operator -- /opt/elsd/bin/elsd ctl --socket "$socket" status
check "a user outside group elsd cannot" bash -c "! runuser -u visitor -- /opt/elsd/bin/elsd ctl --socket $socket status"
check "the daemon's frames (HEARTBEAT in IDLE) reach can1 over the emulated controllers" timeout 20 candump -n 5 can1

note "a test run"
check "start rated-sine-1hz for 2 s" ctl start rated-sine-1hz --duration 2
sleep 1
check "the run ends (IDLE, or FAULT with the drive disabled)" wait_for 60 settled
check "the emulated nodes answered the daemon's SYNC over can0/can1" [ "$(frames_received TORQUE)" -gt 0 ]
note "run outcome: state $(ctl_state); $(journal_of elsd.service | grep -E 'ARMED ->|RUNNING ->|ended:' | tail -n 3 | tr '\n' ' ')"
run_dir=$(ls -d /var/lib/elsd/runs/elsd-* | tail -n1)
ls -l "$run_dir"
check "the run folder is under /var/lib/elsd, owned by elsd" [ "$(stat -c %U "$run_dir")" = elsd ]
check "the run wrote telemetry and the CAN log" test -s "$run_dir/telemetry.rrd" -a -s "$run_dir/can.log"

note "SIGHUP, a crash, SIGTERM"
systemctl reload elsd.service
check "systemctl reload swaps the gains" wait_for 20 bash -c "journalctl -b -u elsd.service -o cat | grep -q 'reload of .* accepted'"
kill -9 "$pid"
check "after a crash systemd restarts the daemon (Restart=on-failure)" \
    wait_for 60 bash -c "[ \"\$(systemctl show -p NRestarts --value elsd.service)\" = 1 ]"
check "and it comes back IDLE, the drive disabled" wait_for 600 is_state IDLE
start=$SECONDS
systemctl stop elsd.service
note "stop took $((SECONDS - start)) s"
check "systemctl stop is an orderly stop: exit 0" [ "$(systemctl show -p ExecMainStatus --value elsd.service)" = 0 ]
check "the daemon logged its orderly stop" bash -c "journalctl -b -u elsd.service -o cat | grep -q 'stopped in state IDLE'"
check "an orderly stop is not restarted" [ "$(systemctl is-active elsd.service)" = inactive ]
last_run=$(ls -d /var/lib/elsd/runs/elsd-* | tail -n1)
mkdir -p /tmp/rerun-home && HOME=/tmp/rerun-home /opt/elsd/bin/rerun analytics disable >/dev/null 2>&1
check "the telemetry recording was finalized (KillMode=mixed): rerun rrd verify" \
    env HOME=/tmp/rerun-home /opt/elsd/bin/rerun rrd verify "$last_run/telemetry.rrd"
systemctl stop emulator-can1.service

# === the bench without hardware: vcan0 =======================================================
note "install.sh --emulator --enable (the operator's 200 Hz files are in place and are kept)"
sed -e 's/\bcan0\b/vcan0/g' "$repo/deploy/bench-can0.yaml" > /etc/elsd/elsd.yaml
to_200hz /etc/elsd/elsd.yaml
cp "$repo/deploy/emulator-vcan0.yaml" /etc/elsd/emulator.yaml
to_200hz /etc/elsd/emulator.yaml
check "install.sh --emulator --enable succeeds" "$repo/deploy/install.sh" --emulator --enable
check "networkd created vcan0 from 80-vcan0.netdev" wait_for 60 test -d /sys/class/net/vcan0
check "plant-emulator.service is active" wait_for 120 systemctl is-active --quiet plant-emulator.service
check "elsd.service is active" systemctl is-active --quiet elsd.service
check "the control socket appears" wait_for 600 test -S "$socket"
check "the daemon is IDLE on vcan0" wait_for 30 is_state IDLE
check "start a 2 s test on the emulator bench" ctl start rated-sine-1hz --duration 2
sleep 1
check "the run ends (IDLE, or FAULT with the drive disabled)" wait_for 60 settled
check "plant-emulator.service answered the daemon's SYNC on vcan0" [ "$(frames_received TORQUE)" -gt 0 ]
note "run outcome: state $(ctl_state); $(journal_of elsd.service | grep -E 'ARMED ->|RUNNING ->|ended:' | tail -n 3 | tr '\n' ' ')"
note "BindsTo: vcan0 goes away"
ip link delete vcan0
check "elsd.service stops when its CAN interface disappears (BindsTo)" wait_for 60 stopped elsd.service
check "with an orderly stop" bash -c "journalctl -b -u elsd.service -o cat | tail -n 5 | grep -q 'stopped in state'"
check "plant-emulator.service stops too" wait_for 60 stopped plant-emulator.service

note "elsd.service journal"
journal_of elsd.service | tail -n 60
echo
if [ "$failures" = 0 ]; then echo "ALL CHECKS PASSED"; exit 0; fi
echo "$failures CHECK(S) FAILED"
exit 1
