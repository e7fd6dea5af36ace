"""``palanquin rehearse``: the whole lab of docs/deploy.md on one machine, as deployed.

Every machine of the lab table is its own Linux network namespace, joined by veth pairs to a
bridge in a namespace of its own, on a private subnet (``10.77.0.0/24``) that exists only inside
the namespaces made here (no default route, nothing in the host's namespace):

============  ==================  ==========================================================
machine       address             runs
============  ==================  ==========================================================
camera PC     10.77.0.2           ``palanquin-router``, ``palanquin-localization`` (units)
r1 ... rN     10.77.0.11 ...      ``palanquin-driver@rI``, ``palanquin-agent@rI`` (units)
world         10.77.0.3,          the physics behind one emulated Robotino REST API per robot
              10.77.0.101 ...     (robot I's at 10.77.0.(100+I):80) and the rendered overhead
                                  camera; no pose frame, no mission (``palanquin sim --world``)
operator      10.77.0.4           ``palanquin operator ...`` and ``palanquin doctor``
============  ==================  ==========================================================

The services are the installed units (``deploy/install.sh --prefix`` into the run directory)
run by a live systemd, PID 1 of a new PID + mount namespace booted with the recipe of
notes/systemd.md (its own ``/run``, ``/tmp``, ``/var/{lib,log,tmp}``, an overlay on ``/etc``, no
tmpfiles or sysusers rules: the host is never touched). Each unit gets one drop-in
(``NetworkNamespacePath=`` of its machine; ``User=root`` and the interpreter's prefix bound
read-only, because the rehearsal reuses this checkout's virtual environment instead of
installing one; see docs/deploy.md).

The rehearsal itself (:func:`operate`, run inside the operator's namespace): first step after
``systemctl start``; ``palanquin doctor`` on r1; the mission from the operator; a watchdog drill
on one agent (SIGUSR1 stalls its loop: systemd's watchdog must kill and restart it and the
formation must go on); a latched stop and its release; the run's figures in ``summary.json``,
every service's journal in ``journal/``, the world's run directory (trace, pictures) in
``world/``.

Needs root, ``ip`` (iproute2), ``unshare``/``nsenter`` (util-linux) and systemd; :func:`preflight`
says what is missing.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

log = logging.getLogger("palanquin.rehearse")

REPO = Path(__file__).resolve().parents[1]
SYSTEMD = Path("/lib/systemd/systemd")
SUBNET = "10.77.0"
CAM_IP, WORLD_IP, OP_IP = f"{SUBNET}.2", f"{SUBNET}.3", f"{SUBNET}.4"
ROUTER_PORT = 7447
REST_PORT = 80
DEFAULT_SCENARIO = "formation_acquisition"
DEFAULT_SCHEME = "idmpc"  # a velocity command: what the REST API takes (tests/inloop explains why)
DEFAULT_DURATION_S = 150.0  # the world's longest run; it ends once the formation has arrived
ARRIVED_M = 0.03  # arrived: COM within 3 cm of the goal and every robot within 3 cm of its place


def robot_ip(i: int) -> str:
    return f"{SUBNET}.{11 + i}"


def api_ip(i: int) -> str:
    return f"{SUBNET}.{101 + i}"


def preflight() -> str | None:
    """Why this machine cannot run the rehearsal, or None."""
    if os.geteuid() != 0:
        return "needs root (network namespaces, a live systemd)"
    for tool in ("ip", "unshare", "nsenter", "mount"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed (iproute2 / util-linux)"
    if not SYSTEMD.exists():
        return f"no systemd at {SYSTEMD} (apt-get install systemd)"
    probe = f"pqprobe{secrets.token_hex(2)}"
    if subprocess.run(["ip", "netns", "add", probe], capture_output=True).returncode != 0:
        return "the kernel or this container does not allow network namespaces ('ip netns add' failed)"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _run(*argv: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), check=check, capture_output=True, text=True, **kw)


@dataclass
class Lab:
    """The namespaces, the installed tree and the live systemd of one rehearsal."""

    out: Path
    robots: list[str]
    tag: str = field(default_factory=lambda: secrets.token_hex(2))
    systemd_pid: int | None = None
    unshare: subprocess.Popen | None = None
    netns: list[str] = field(default_factory=list)

    def ns(self, machine: str) -> str:
        return f"pq{self.tag}-{machine}"

    @property
    def machines(self) -> dict[str, list[str]]:
        """Machine -> its addresses (the first is its own)."""
        m = {"cam": [CAM_IP], "world": [WORLD_IP] + [api_ip(i) for i in range(len(self.robots))],
             "op": [OP_IP]}
        m.update({rid: [robot_ip(i)] for i, rid in enumerate(self.robots)})
        return m

    # -- the network -----------------------------------------------------------------------------
    def make_network(self) -> None:
        lan = self.ns("lan")
        _run("ip", "netns", "add", lan)
        self.netns.append(lan)
        _run("ip", "-n", lan, "link", "add", "br0", "type", "bridge")
        _run("ip", "-n", lan, "link", "set", "br0", "up")
        for j, (machine, addrs) in enumerate(self.machines.items()):
            ns = self.ns(machine)
            _run("ip", "netns", "add", ns)
            self.netns.append(ns)
            a, b = f"pq{self.tag}a{j}", f"pq{self.tag}b{j}"
            _run("ip", "link", "add", a, "type", "veth", "peer", "name", b)
            _run("ip", "link", "set", a, "netns", lan)
            _run("ip", "link", "set", b, "netns", ns)
            _run("ip", "-n", lan, "link", "set", a, "master", "br0", "up")
            _run("ip", "-n", ns, "link", "set", b, "name", "eth0")
            for addr in addrs:
                _run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _run("ip", "-n", ns, "link", "set", "eth0", "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")

    # -- the installed tree --------------------------------------------------------------------
    def install(self, scenario_name: str, scheme: str) -> dict:
        """install.sh --prefix into out/tree, and this lab's fleet file, env files, calibration."""
        tree = self.out / "tree"
        res = _run("bash", str(REPO / "deploy" / "install.sh"), "--prefix", str(tree), "--skip-pip")
        (self.out / "install.log").write_text(res.stdout + res.stderr)
        etc = tree / "etc" / "palanquin"
        from contract.config.loader import builtin_dir
        from contract.config.scenario import load_scenario

        base = load_scenario(scenario_name)
        fleet_doc = {
            "extends": str(builtin_dir("fleets") / f"{Path(str(base.fleet.source)).stem}.yaml"),
            "controller": {"scheme": scheme},
            "network": {"mode": "client", "listen": [], "connect": [f"tcp/{CAM_IP}:{ROUTER_PORT}"],
                        "multicast_scouting": False},
            "camera": {"intrinsics_file": "calib/intrinsics.yaml", "floor_file": "calib/floor.yaml"},
            "driver": {"robotino_urls": {rid: f"http://{api_ip(i)}:{REST_PORT}"
                                         for i, rid in enumerate(self.robots)}},
        }
        (etc / "fleet.yaml").write_text("# the rehearsal's fleet file (palanquin rehearse)\n"
                                        + yaml.safe_dump(fleet_doc, sort_keys=False))
        import dataclasses

        from contract.config.fleet import load_fleet
        from palanquin.sim_service import rendered_localization, write_camera_calibration

        # the scenario with this fleet file, as `palanquin sim --config` reads it on the world host
        scenario = dataclasses.replace(base, fleet=load_fleet(etc / "fleet.yaml"))
        write_camera_calibration(rendered_localization(scenario), etc / "calib")
        (etc / "localization.env").write_text("CAMERA_SOURCE=zenoh\n")
        # The router carries the rendered camera's frames too (a real camera's go over its cable):
        # the deploy router with the services' transmit queue (network.tx_queue_batches batches,
        # a longer wait before dropping), so a 1600 x 1600 frame is not dropped in its queue.
        import zenoh

        rcfg = zenoh.Config.from_file(str(etc / "zenoh" / "router.json5"))
        for prio in ("real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low"):
            batches = scenario.fleet.network.tx_queue_batches
            rcfg.insert_json5(f"transport/link/tx/queue/size/{prio}", json.dumps(batches))
        rcfg.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "50000")
        # One host plays every machine: Zenoh would move big payloads into shared memory, which the
        # units' private /dev/shm cannot open (machines of a real lab share none). Off on the router
        # means off on every link, since every service is its client.
        rcfg.insert_json5("transport/shared_memory/enabled", "false")
        (etc / "zenoh" / "rehearsal-router.json5").write_text(str(rcfg))
        (etc / "router.env").write_text("ROUTER_CONFIG=/etc/palanquin/zenoh/rehearsal-router.json5\n")
        return {"scenario": scenario, "fleet_file": etc / "fleet.yaml", "tree": tree}

    # -- the live systemd ----------------------------------------------------------------------
    def units(self, scenario, duration_s: float) -> Path:
        """The installed units plus one drop-in each, and the world's unit, in out/units."""
        units = self.out / "units"
        units.mkdir(parents=True, exist_ok=True)
        for f in (self.out / "tree" / "etc" / "systemd" / "system").glob("*.service"):
            shutil.copy(f, units / f.name)
        pyprefix = sys.base_prefix
        placement = {"palanquin-router.service": "cam", "palanquin-localization.service": "cam"}
        for rid in self.robots:
            placement[f"palanquin-agent@{rid}.service"] = rid
            placement[f"palanquin-driver@{rid}.service"] = rid
        for unit, machine in placement.items():
            d = units / f"{unit}.d"
            d.mkdir(exist_ok=True)
            (d / "rehearsal.conf").write_text(textwrap.dedent(f"""\
                # palanquin rehearse: this unit runs on machine {machine} (its network namespace).
                # The rehearsal reuses the checkout's virtual environment (bound at
                # /opt/palanquin/venv), whose interpreter lives under {pyprefix}: run as root (no
                # palanquin user on this host) and see that prefix through ProtectHome.
                [Service]
                NetworkNamespacePath=/run/netns/{self.ns(machine)}
                User=root
                Group=root
                ProtectHome=tmpfs
                BindReadOnlyPaths={pyprefix}
                """))
        hosts = ",".join(api_ip(i) for i in range(len(self.robots)))
        (units / "palanquin-world.service").write_text(textwrap.dedent(f"""\
            # The rehearsal's world host: physics, the robots' REST APIs, the rendered camera.
            [Unit]
            Description=palanquin rehearsal world (physics behind the Robotino REST APIs)
            [Service]
            Type=simple
            NetworkNamespacePath=/run/netns/{self.ns('world')}
            Environment=PYTHONUNBUFFERED=1
            ExecStart=/opt/palanquin/venv/bin/palanquin sim --scenario {scenario.name} \\
                --config /etc/palanquin/fleet.yaml --world --rest-hosts {hosts} --rest-port {REST_PORT} \\
                --duration {duration_s:g} --start-timeout 180 --out {self.out / 'world'}
            """))
        return units

    def boot(self, units: Path) -> None:
        """systemd as PID 1 of a new PID + mount namespace (notes/systemd.md), host untouched."""
        w = self.out / "ns"
        for d in ("keep", "empty", "etc-upper", "etc-work"):
            (w / d).mkdir(parents=True, exist_ok=True)
        venv = Path(sys.prefix)
        script = w / "boot.sh"
        script.write_text(textwrap.dedent(f"""\
            set -e
            mount --rbind /run/netns {w}/keep          # network namespaces made BEFORE this
            mount -t tmpfs tmpfs /run
            mkdir -p /run/netns && mount --rbind {w}/keep /run/netns
            mount --bind {w}/empty /usr/lib/tmpfiles.d  # no tmpfiles rules
            mount --bind {w}/empty /etc/tmpfiles.d
            mount --bind {w}/empty /usr/lib/sysusers.d
            mount -t tmpfs tmpfs /tmp
            mount -t tmpfs tmpfs /var/tmp
            mount -t tmpfs tmpfs /var/lib
            mount -t tmpfs tmpfs /var/log
            # /etc: an overlay (writes land in the run directory); the installed configuration
            mount -t overlay overlay -o lowerdir=/etc,upperdir={w}/etc-upper,workdir={w}/etc-work /etc
            mkdir -p /etc/palanquin && mount --bind {self.out}/tree/etc/palanquin /etc/palanquin
            mount -t tmpfs tmpfs /opt
            mkdir -p /opt/palanquin && mount --bind {self.out}/tree/opt/palanquin /opt/palanquin
            mount --bind {venv} /opt/palanquin/venv
            mkdir -p /run/systemd/system && cp -r {units}/. /run/systemd/system/
            exec env container=other {SYSTEMD} --system --unit=basic.target --log-target=null
            """))
        (w / "log").mkdir(exist_ok=True)
        self.unshare = subprocess.Popen(
            ["unshare", "--pid", "--fork", "--mount", "--mount-proc", "--propagation", "private",
             "bash", str(script)], stdout=(w / "log" / "boot.out").open("w"), stderr=subprocess.STDOUT,
            start_new_session=True)
        deadline = time.monotonic() + 30
        while self.systemd_pid is None:
            children = _run("pgrep", "-P", str(self.unshare.pid), check=False).stdout.split()
            for c in children:
                try:
                    if Path(f"/proc/{c}/exe").resolve() == SYSTEMD.resolve():
                        self.systemd_pid = int(c)
                except OSError:
                    pass
            if self.unshare.poll() is not None:
                raise RuntimeError(f"the namespace's boot failed: {(w / 'log' / 'boot.out').read_text()}")
            if time.monotonic() > deadline:
                raise RuntimeError("systemd did not start in its namespace within 30 s")
            time.sleep(0.1)
        deadline = time.monotonic() + 60
        while True:
            state = self.systemctl("is-system-running", check=False).stdout.strip()
            if state in ("running", "degraded"):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"systemd in its namespace: {state!r} after 60 s")
            time.sleep(0.2)

    def nsenter(self, *argv: str, check: bool = True) -> subprocess.CompletedProcess:
        return _run("nsenter", "-t", str(self.systemd_pid), "-m", "-p", *argv, check=check)

    def systemctl(self, *argv: str, check: bool = True) -> subprocess.CompletedProcess:
        return self.nsenter("systemctl", *argv, check=check)

    def journals(self, units: list[str]) -> None:
        d = self.out / "journal"
        d.mkdir(exist_ok=True)
        for u in units:
            res = self.nsenter("journalctl", "-u", u, "--no-pager", "-o", "short-precise", check=False)
            (d / f"{u}.log").write_text(res.stdout + res.stderr)

    def close(self) -> None:
        if self.systemd_pid is not None:
            try:
                os.kill(self.systemd_pid, signal.SIGKILL)  # PID 1 of the namespace: all of it goes
            except ProcessLookupError:
                pass
        if self.unshare is not None:
            try:
                self.unshare.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.unshare.pid, signal.SIGKILL)
        for ns in reversed(self.netns):
            _run("ip", "netns", "del", ns, check=False)


def rehearse(out: Path, *, scenario_name: str = DEFAULT_SCENARIO, scheme: str = DEFAULT_SCHEME,
             duration_s: float | None = None) -> dict:
    """Run the rehearsal; returns (and writes) ``out/summary.json``. RuntimeError on setup failure."""
    from contract.config.scenario import load_scenario

    out = out.resolve()
    if out == Path("/tmp") or Path("/tmp") in out.parents:
        raise ValueError(f"{out}: the run directory must not be under /tmp (the namespace has its own /tmp)")
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    base = load_scenario(scenario_name)
    duration_s = duration_s or DEFAULT_DURATION_S
    lab = Lab(out, list(base.fleet.ids))
    summary: dict = {"scenario": scenario_name, "scheme": scheme, "robots": lab.robots,
                     "machines": lab.machines, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    all_units = ["palanquin-router.service", "palanquin-localization.service", "palanquin-world.service"]
    all_units += [f"palanquin-{s}@{r}.service" for r in lab.robots for s in ("driver", "agent")]
    try:
        lab.make_network()
        inst = lab.install(scenario_name, scheme)
        units = lab.units(inst["scenario"], duration_s)
        t0 = time.monotonic()
        lab.boot(units)
        summary["boot_s"] = time.monotonic() - t0
        state = {"systemd_pid": lab.systemd_pid, "fleet_file": str(inst["fleet_file"]), "out": str(out),
                 "robots": lab.robots, "ns": {m: lab.ns(m) for m in lab.machines},
                 "mission": [list(map(float, p)) for p in inst["scenario"].reference.mission_m],
                 "duration_s": duration_s}
        (out / "state.json").write_text(json.dumps(state, indent=2))
        t_start_wall = time.time()
        # The camera PC first (clients need their router: the robots wait for it the same way,
        # docs/deploy.md "Start"), then everything else at once.
        lab.systemctl("start", "palanquin-router.service")
        lab.systemctl("start", "--no-block", *all_units[1:])
        state["t_start_wall"] = t_start_wall
        (out / "state.json").write_text(json.dumps(state, indent=2))
        argv = ["ip", "netns", "exec", lab.ns("op"), sys.executable, "-m", "palanquin.rehearsal",
                str(out / "state.json")]
        op = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 240)
        (out / "operate.log").write_text(op.stdout + op.stderr)
        figures = json.loads((out / "operate.json").read_text()) if (out / "operate.json").exists() else {}
        summary.update(figures)
        summary["operate_exit"] = op.returncode
        world = out / "world" / "summary.json"
        if world.exists():
            summary["world"] = json.loads(world.read_text())
        for u in all_units:
            summary.setdefault("units", {})[u] = lab.systemctl(
                "show", u, "-p", "ActiveState,Result,NRestarts,ExecMainStatus", check=False).stdout.split()
        lab.journals(all_units)
    finally:
        lab.close()
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def stop_figures(posts: dict[str, list[list[float]]], t_stop: float, t_release: float) -> dict:
    """From every robot's REST POSTs ``[t, vx, vy, omega]`` (monotonic clock): the stop latency
    (publication of the stop -> the first exact-zero POST), whether every POST from then until
    the release was zero, and whether the robot was driven again after the release."""
    import numpy as np

    lat, held, moving = {}, {}, {}
    for rid, rows in posts.items():
        a = np.array(rows, dtype=float).reshape(-1, 4)
        zero = a[(a[:, 0] >= t_stop) & np.all(a[:, 1:] == 0.0, axis=1)]
        if not len(zero):
            lat[rid], held[rid] = None, False
        else:
            lat[rid] = float(zero[0, 0] - t_stop)
            during = a[(a[:, 0] >= zero[0, 0]) & (a[:, 0] < t_release)]
            held[rid] = bool(np.all(during[:, 1:] == 0.0))
        moving[rid] = bool(np.any(a[a[:, 0] > t_release][:, 1:] != 0.0))
    return {"stop_latency_s": lat, "zero_while_stopped": held, "moving_after_release": moving}


# -- the operator's part, run inside the operator's namespace --------------------------------------
def operate(state_file: Path) -> int:
    """Measure and drive the rehearsal from the operator's machine; writes out/operate.json."""
    import numpy as np

    from contract import keys
    from contract.config.fleet import load_fleet
    from contract.messages import PoseFrame, Telemetry
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    st = json.loads(state_file.read_text())
    out = Path(st["out"])
    fleet = load_fleet(st["fleet_file"])
    pid = str(st["systemd_pid"])
    figures: dict = {}
    palanquin = [sys.executable, "-m", "palanquin.cli"]
    fleet_args = ["--config", st["fleet_file"]]

    def systemctl(*argv: str) -> subprocess.CompletedProcess:
        return _run("nsenter", "-t", pid, "-m", "-p", "systemctl", *argv, check=False)

    issued: dict[str, float] = {}  # verb -> when it was published, on this machine's monotonic clock

    def operator(*verb: str) -> int:
        res = _run(*palanquin, "operator", *fleet_args, *verb, check=False)
        log.info("operator %s: %s%s", " ".join(verb), res.stdout.strip(), res.stderr.strip())
        if "revision " in res.stdout:  # the revision is the operator's clock at publication [ns]
            rev = int(res.stdout.split("revision ")[1].split(",")[0])
            issued[verb[0]] = rev * 1e-9 - (time.time() - time.monotonic())
        return res.returncode

    bus = ZenohBus.open(fleet.network, Decoder.for_fleet(fleet))
    tel = bus.subscribe(keys.robot(fleet.name, "*", "telemetry"), depth=4096)
    poses = bus.subscribe(keys.pose(fleet.name), latest_only=True)
    heard: list[tuple[float, float, Telemetry]] = []  # (wall, monotonic, telemetry)

    def pump(until_s: float) -> None:
        while time.monotonic() < until_s:
            bus.wait([tel], min(until_s, time.monotonic() + 0.1))
            now_w, now_m = time.time(), time.monotonic()
            heard.extend((now_w, now_m, r.msg) for r in tel.take() if isinstance(r.msg, Telemetry))

    def wait_until(cond, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            pump(min(end, time.monotonic() + 0.2))
        return cond()

    try:
        n = fleet.n
        ok = wait_until(lambda: len({t.robot for _, _, t in heard}) == n, 180.0)
        figures["first_step_all_agents"] = ok
        if ok:
            firsts = {}
            for w, _, t in heard:
                firsts.setdefault(t.robot, w)
            figures["start_to_first_step_s"] = max(firsts.values()) - st["t_start_wall"]
        doctor = _run("ip", "netns", "exec", st["ns"][fleet.ids[0]], *palanquin, "doctor", *fleet_args,
                      "--robot", fleet.ids[0], check=False)
        (out / "doctor.txt").write_text(doctor.stdout + doctor.stderr)
        figures["doctor_exit"] = doctor.returncode
        wp = out / "mission.yaml"
        wp.write_text(yaml.safe_dump({"waypoints": st["mission"]}))
        figures["mission_exit"] = operator("mission", "--file", str(wp))
        t_mission = time.monotonic()
        moving = wait_until(lambda: any(not t.stopped and m > t_mission for _, m, t in heard), 20.0)
        figures["agents_driving_after_mission"] = moving
        figures["agent_status"] = {  # systemd's STATUS= line of each agent: why it holds, if it does
            rid: systemctl("show", f"palanquin-agent@{rid}.service", "-p", "StatusText",
                           "--value").stdout.strip() for rid in fleet.ids}
        pump(time.monotonic() + 2.0)
        # the watchdog drill on the second robot's agent
        victim = fleet.ids[1 % n]
        t_drill = time.monotonic()
        systemctl("kill", "-s", "SIGUSR1", f"palanquin-agent@{victim}.service")
        unit = f"palanquin-agent@{victim}.service"
        def nrestarts() -> str:
            return systemctl("show", unit, "-p", "NRestarts", "--value").stdout.strip()

        restarted = wait_until(lambda: nrestarts() not in ("", "0"), 30.0)
        vi = fleet.index(victim)
        # the stalled loop publishes nothing: telemetry after the drill is the new process's
        back = wait_until(lambda: restarted and any(t.robot == vi and m > t_drill + 0.5 for _, m, t in heard),
                          60.0)
        figures["watchdog_restarted"] = restarted
        figures["watchdog_agent_back"] = back
        if back:
            t_back = min(m for _, m, t in heard if t.robot == vi and m > t_drill + 0.5)
            figures["watchdog_recovery_s"] = t_back - t_drill
        pump(time.monotonic() + 1.0)
        # the latched stop and its release (times: when the operator published them)
        figures["stop_exit"] = operator("stop")
        pump(time.monotonic() + 1.0)
        figures["resume_while_stopped_exit"] = operator("resume")
        figures["release_exit"] = operator("release")
        t_stop, t_release = issued.get("stop", float("nan")), issued.get("release", float("nan"))
        figures["t_stop_monotonic"], figures["t_release_monotonic"] = t_stop, t_release
        status = _run(*palanquin, "operator", *fleet_args, "status", "--json", check=False)
        (out / "status.json").write_text(status.stdout)
        # until the formation has arrived (seen by the camera PC's pose frames), then end the world
        goal, offsets = np.asarray(st["mission"][-1]), fleet.offsets_m

        def arrived() -> bool:
            got = poses.latest()
            if got is None or not isinstance(got.msg, PoseFrame) or not got.msg.seen.all():
                return False
            p = got.msg.positions
            com = p.mean(axis=0)
            return bool(np.linalg.norm(com - goal) < ARRIVED_M
                        and np.abs(p - com - offsets).max() < ARRIVED_M)

        figures["arrived"] = wait_until(arrived, st["duration_s"])
        systemctl("stop", "palanquin-world.service")
        figures["telemetry"] = [{"robot": t.robot, "k": t.k, "stopped": t.stopped, "t_monotonic": m}
                                for _, m, t in heard]
        posts_file = out / "world" / "rest_posts.json"
        if posts_file.exists():
            figures.update(stop_figures(json.loads(posts_file.read_text()), t_stop, t_release))
    finally:
        bus.close()
        (out / "operate.json").write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sys.exit(operate(Path(sys.argv[1])))
