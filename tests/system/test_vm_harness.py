"""The one QEMU harness of tests/vm (qemu.sh, init.sh) as both runners use it, up to the boot: a
stand-in `qemu-system-x86_64` on PATH records the command line it is given and writes the
guest's exit code, so what the guest would be told (kernel command line, shares, devices, the
job script, the initramfs) is checked without a VM. The guests themselves run in CI
(`.ci/run`) and by hand (tests/vm/README.md)."""
from __future__ import annotations

import gzip
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VM = ROOT / "tests" / "vm"
RUNNERS = ("run_vcan_tests.sh", "run_deploy_check.sh")

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="the VM scripts refuse to run as non-root")


@pytest.mark.parametrize("name", sorted(p.name for p in VM.glob("*.sh")))
def test_vm_script_parses(name):
    subprocess.run(["bash", "-n", str(VM / name)], check=True)


@pytest.mark.parametrize("runner", RUNNERS)
def test_each_runner_boots_through_the_shared_harness_and_names_a_job_init_knows(runner):
    text = (VM / runner).read_text()
    assert 'source "$(dirname "${BASH_SOURCE[0]}")/qemu.sh"' in text
    assert re.search(r"^vm_boot ", text, re.M) and "qemu-system-x86_64 \\" not in text
    (job,) = re.findall(r"els_job=([a-z-]+)", text)
    assert re.search(rf"^    {re.escape(job)}\) ", (VM / "init.sh").read_text(), re.M)


def stand_ins(tmp_path: Path) -> dict:
    """PATH with a recording qemu, candump and a python (ELS_VM_PYTHON) whose `-m elsd.precompile`
    is a no-op;
    a cache whose kernel, busybox (its cpio lists the files), udev and wheels are in place, so
    that nothing is downloaded."""
    bin_dir, cache = tmp_path / "bin", tmp_path / "cache"
    bin_dir.mkdir()
    scripts = {
        "qemu-system-x86_64": f"""\
            if [ "$1 $2" = "-device help" ]; then echo 'name "kvaser_pci"'; exit 0; fi
            printf '%s\\n' "$@" > {tmp_path}/qemu-args
            out=$(printf '%s\\n' "$@" | sed -n 's/.*els_out=\\([^ ]*\\).*/\\1/p')
            echo 3 > "$out/exit-code"; echo "check log" > "$out/check.log"
            """,
        "candump": "exit 0\n",
        "python": f"""\
            [ "$1 $2" = "-m elsd.precompile" ] && exit 0
            [ "$1" = -c ] && [ "$2" = "import sys; print(sys.executable)" ] && {{ echo "$0"; exit 0; }}
            exec {sys.executable} "$@"
            """,
    }
    for name, body in scripts.items():
        (bin_dir / name).write_text("#!/bin/bash\n" + textwrap.dedent(body))
        (bin_dir / name).chmod(0o755)
    busybox = cache / "busybox" / "bin" / "busybox"
    busybox.parent.mkdir(parents=True)
    busybox.write_text('#!/bin/bash\n[ "$1" = cpio ] && exec cat\nexit 1\n')
    busybox.chmod(0o755)
    for modules in ("virtio_pci 9pnet_virtio 9p can-raw vcan",
                    "virtio_pci 9pnet_virtio 9p overlay can-raw vcan kvaser_pci"):
        key = subprocess.run(["md5sum"], input=modules + "\n", capture_output=True, text=True).stdout[:8]
        kdir = cache / f"kernel-linux-image-6.1.0-50-rt-amd64-unsigned-{key}"
        (kdir / "modules").mkdir(parents=True)
        (kdir / "vmlinuz").touch()
        for name in modules.split():
            (kdir / "modules" / f"{name}.ko").touch()
        (kdir / "modules.order").write_text("\n".join(modules.split()) + "\n")
    (cache / "udev-root" / "usr" / "bin").mkdir(parents=True)
    (cache / "udev-root" / "usr" / "bin" / "udevadm").write_text("")
    (cache / "udev-root" / "usr" / "bin" / "udevadm").chmod(0o755)
    (cache / "wheels").mkdir()
    (cache / "wheels" / ".complete").touch()
    return {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "ELS_VM_CACHE": str(cache),
            "ELS_VM_KERNEL_PKG": "linux-image-6.1.0-50-rt-amd64-unsigned"}


def initramfs_files(cache: Path) -> set[str]:
    return set(gzip.decompress((cache / "initramfs.cpio.gz").read_bytes()).decode().split())


@needs_root
def test_the_socketcan_run_boots_the_tests_job_with_the_pytest_command(tmp_path):
    env = stand_ins(tmp_path)
    out = tmp_path / "out"
    result = subprocess.run([str(VM / "run_vcan_tests.sh"), "tests/system/test_socketcan_smoke.py", "-x"],
                            env={**env, "ELS_VM_OUT": str(out), "ELS_VM_PYTHON": str(tmp_path / "bin" / "python")},
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 3, result.stderr          # the guest's exit code
    args = (tmp_path / "qemu-args").read_text().splitlines()
    append = args[args.index("-append") + 1]
    assert append == (f"console=ttyS0 quiet panic=-1 edd=off tsc=reliable els_job=tests els_repo={ROOT} "
                      f"els_out={out} els_can=vcan0")
    assert args[args.index("-m") + 1] == "1024" and "kvaser_pci,canbus=canbus0" not in args
    assert f"local,id=repo,path={ROOT},security_model=none,readonly=on,multidevs=remap" in args
    job = (out / "job.sh").read_text()
    assert (f"/bin/python -m pytest -m socketcan\\ and\\ not\\ benchmark -p no:cacheprovider "
            f"--junitxml={out}/junit.xml --basetemp=/run/els/pytest tests/system/test_socketcan_smoke.py -x\n"
            in job)
    assert "ELS_SOCKETCAN_REQUIRED=1" in job
    files = initramfs_files(Path(env["ELS_VM_CACHE"]))
    assert {"./init", "./bin/busybox", "./etc/els-modules", "./lib/modules/vcan.ko"} <= files
    assert "./lib/modules/kvaser_pci.ko" not in files


@needs_root
def test_the_deploy_check_boots_systemd_on_a_frozen_checkout_with_two_can_controllers(tmp_path):
    env = stand_ins(tmp_path)
    out = tmp_path / "out-deploy"
    result = subprocess.run([str(VM / "run_deploy_check.sh")], env={**env, "ELS_VM_DEPLOY_OUT": str(out)},
                            capture_output=True, text=True, timeout=120)
    if result.returncode == 77:                           # no dpkg-deb, /usr/bin/python3 or systemd here
        pytest.skip(result.stderr.strip().splitlines()[-1])
    assert result.returncode == 3, result.stderr
    assert result.stdout == "check log\n"
    args = (tmp_path / "qemu-args").read_text().splitlines()
    append = args[args.index("-append") + 1]
    assert append == (f"console=ttyS0 panic=-1 edd=off systemd.show_status=0 els_job=deploy-check "
                      f"els_repo={out}/src els_out={out}")
    assert args[args.index("-m") + 1] == "6144" and args.count("kvaser_pci,canbus=canbus0") == 2
    assert (out / "src" / "tests" / "vm" / "deploy_check.sh").exists()       # what the unit runs
    assert not (out / "src" / ".git").exists()
    assert "./lib/modules/kvaser_pci.ko" in initramfs_files(Path(env["ELS_VM_CACHE"]))
