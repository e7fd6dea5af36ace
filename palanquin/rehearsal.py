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

The services are the installed units run by a live systemd, PID 1 of a new PID + mount namespace
booted with the recipe of notes/systemd.md (its own ``/run``, ``/tmp``, ``/var/{lib,log,tmp}``,
an overlay on ``/etc``, no tmpfiles or sysusers rules: the host is never touched; host paths
under /tmp the lab needs are bound back over its private /tmp). ``deploy/install.sh --prefix``
installs into the run directory's ``tree/`` with a virtual environment of its own (the project
pip-installed from the checkout, the third-party packages hard links of this interpreter's);
the namespace mounts it at ``/opt/palanquin`` and ``/etc/palanquin`` and makes the service user
``palanquin``, so every unit runs as installed: that user, the prefix's interpreter, the units'
hardening. Each unit gets one drop-in: ``NetworkNamespacePath=`` of its machine (and, where the
host's Python lives under a home directory, that directory bound through ``ProtectHome``).

``secure`` (``palanquin rehearse --secure``): section 9 of docs/deploy.md, done here: a lab CA and
one certificate per machine, a password per service, ``router-secure.json5`` (plus a rule for
the world host), one client file per service handed to the units by their env files.

The rehearsal itself (:func:`operate`, run inside the operator's namespace; the operator's
commands and the doctor are the installed ``palanquin`` on their machine): first step after
``systemctl start``; ``palanquin doctor`` on r1; the mission from the operator; a watchdog drill
on one agent (SIGUSR1 stalls its loop: systemd's watchdog must kill and restart it and the
formation must drive on), with ``secure`` meanwhile the access-control drills (a robot acting as
another robot, and as the operator); a latched stop and its release; the plate's arrival. The
run's figures in ``summary.json`` (:func:`verdict` reads them), ``rehearsal.png``, every
service's journal in ``journal/``, the world's run directory (trace, plate, pictures) in
``world/``.

Needs root, ``ip`` (iproute2), ``unshare``/``nsenter`` (util-linux), ``useradd``, ``openssl`` and
systemd, run from a virtual environment; :func:`preflight` says what is missing.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import sysconfig
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

log = logging.getLogger("palanquin.rehearse")

REPO = Path(__file__).resolve().parents[1]
SYSTEMD = Path("/lib/systemd/systemd")
HOST_TMP = Path("/tmp")
SUBNET = "10.77.0"
CAM_IP, WORLD_IP, OP_IP = f"{SUBNET}.2", f"{SUBNET}.3", f"{SUBNET}.4"
ROUTER_PORT = 7447
REST_PORT = 80
FLEET_NAME = "lab"  # the fleet name of deploy/fleet.example.yaml, which router-secure.json5's rules name
DEFAULT_SCENARIO = "plate_hold"  # five robots carry a plate, held by friction only, to its setpoint
DEFAULT_SCHEME = "idmpc"  # a velocity command: what the REST API takes (tests/inloop explains why)
DEFAULT_DURATION_S = 150.0  # the world's longest run; it ends once the formation has arrived
ARRIVED_M = 0.03  # arrived: COM within 3 cm of the goal and every robot within 3 cm of its place
STOP_WITHIN_S = 0.3  # the bound: a latched stop brings every robot to zero within 300 ms
STOP_ATTEMPTS = 3  # stops until one meets a driving formation (a loaded machine's agents hold at times)
RECOVERED_STEPS = 3  # after the watchdog drill: every agent's last 3 steps drove (none held its robot)
SERVICE_USER = "palanquin"  # the units' User= (deploy/*.service), made in the namespace as install.sh does
# TLS identities of the secure variant: one certificate per machine (docs/deploy.md, section 9); the
# world stands in for the camera's cable, so it gets one too (and one rule: rehearsal_acl)
WORLD_USER = "world"


def robot_ip(i: int) -> str:
    return f"{SUBNET}.{11 + i}"


def api_ip(i: int) -> str:
    return f"{SUBNET}.{101 + i}"


def under(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def preflight() -> str | None:
    """Why this machine cannot run the rehearsal, or None."""
    if os.geteuid() != 0:
        return "needs root (network namespaces, a live systemd)"
    for tool in ("ip", "unshare", "nsenter", "mount", "useradd", "openssl"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed (iproute2 / util-linux / passwd / openssl)"
    if not SYSTEMD.exists():
        return f"no systemd at {SYSTEMD} (apt-get install systemd)"
    if sys.prefix == sys.base_prefix:
        return "not run from a virtual environment (the installed prefix borrows its packages)"
    probe = f"pqprobe{secrets.token_hex(2)}"
    if subprocess.run(["ip", "netns", "add", probe], capture_output=True).returncode != 0:
        return "the kernel or this container does not allow network namespaces ('ip netns add' failed)"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _run(*argv: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), check=check, capture_output=True, text=True, **kw)


def _checked(res: subprocess.CompletedProcess, what: str, log_file: Path) -> None:
    with log_file.open("a") as fh:
        fh.write(res.stdout + res.stderr)
    if res.returncode != 0:
        raise RuntimeError(f"{what} failed (exit {res.returncode}); see {log_file}")


# -- the secure variant's material: a lab CA, one certificate per machine, one user per service ---------
def make_certificates(d: Path, machines: list[str], router_ip: str) -> None:
    """A throw-away lab CA and one certificate per machine in ``d`` (EC P-256: fast to make); the
    router's names its address."""
    d.mkdir(parents=True, exist_ok=True)
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")

    def openssl(*args: str) -> None:
        _run("openssl", *args, cwd=d)

    openssl("req", "-x509", *ec, "-days", "2", "-subj", "/CN=palanquin rehearsal CA", "-keyout", "ca.key",
            "-out", "ca.pem")
    for name in machines:
        san = f"IP:{router_ip}" if name == "router" else f"DNS:{name}"
        openssl("req", *ec, "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.csr")
        (d / f"{name}.ext").write_text(f"subjectAltName={san}\n")
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.pem")
    (d / "ca.key").unlink()  # nobody in the lab needs the CA's key once the certificates exist


def machine_of(user: str) -> str:
    """The machine whose certificate a service presents (docs/deploy.md, section 9)."""
    special = {"localization": "cam", "operator": "operator", WORLD_USER: WORLD_USER}
    return special.get(user, user.split("-")[0])


def client_config(template: Path, user: str, password: str, machine: str, tls_dir: str,
                  tx_queue_batches: int):
    """deploy/zenoh/robot-client-secure.json5 for one service: the router's address, the machine's
    certificate, the service's user and password (section 9 of docs/deploy.md), the services'
    transmit queue (``network.tx_queue_batches``), shared memory off (see :meth:`Lab.install`)."""
    import zenoh

    cfg = zenoh.Config.from_file(str(template))
    cfg.insert_json5("connect/endpoints", json.dumps([f"tls/{CAM_IP}:{ROUTER_PORT}"]))
    for k, v in (("root_ca_certificate", "ca.pem"), ("connect_certificate", f"{machine}.pem"),
                 ("connect_private_key", f"{machine}.key")):
        cfg.insert_json5(f"transport/link/tls/{k}", json.dumps(f"{tls_dir}/{v}"))
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    _service_queues(cfg, tx_queue_batches)
    return cfg


def _service_queues(cfg, batches: int) -> None:
    # The router carries the rendered camera's frames too (a real camera's go over its cable): the
    # services' transmit queue and a longer wait before dropping, so a frame is not dropped in a
    # queue. One host plays every machine: Zenoh would move big payloads into shared memory, which
    # the units' private /dev/shm cannot open (machines of a real lab share none).
    for prio in ("real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low"):
        cfg.insert_json5(f"transport/link/tx/queue/size/{prio}", json.dumps(batches))
    cfg.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "50000")
    cfg.insert_json5("transport/shared_memory/enabled", "false")


def rehearsal_acl(cfg) -> None:
    """router-secure.json5's policy plus the world host (the rehearsal's stand-in for the room):
    it may publish what a room gives the lab, the overhead camera's frames (over a cable in a real
    lab), the plate's ground truth and its own liveliness token; it observes like everyone."""
    acl = json.loads(cfg.get_json("access_control"))

    def clean(d: dict) -> dict:
        return {k: v for k, v in d.items() if v is not None}

    fleet = f"palanquin/{FLEET_NAME}"
    rules = [clean(r) for r in acl["rules"]] + [{
        "id": "world", "permission": "allow", "flows": ["ingress"],
        "messages": ["put", "delete", "liveliness_token"],
        "key_exprs": [f"{fleet}/camera/*/image", f"{fleet}/plate", f"{fleet}/alive/sim/*"]}]
    subjects = [clean(s) for s in acl["subjects"]]
    for s in subjects:
        if s["id"] == "everyone":
            s["usernames"] = [*s["usernames"], WORLD_USER]
    subjects.append({"id": WORLD_USER, "cert_common_names": [WORLD_USER], "usernames": [WORLD_USER]})
    policies = [clean(p) for p in acl["policies"]] + [{"rules": ["world"], "subjects": [WORLD_USER]}]
    for k, v in (("rules", rules), ("subjects", subjects), ("policies", policies)):
        cfg.insert_json5(f"access_control/{k}", json.dumps(v))


@dataclass
class Lab:
    """The namespaces, the installed tree and the live systemd of one rehearsal."""

    out: Path
    robots: list[str]
    secure: bool = False
    tag: str = field(default_factory=lambda: secrets.token_hex(2))
    systemd_pid: int | None = None
    unshare: subprocess.Popen | None = None
    netns: list[str] = field(default_factory=list)
    passwords: dict[str, str] = field(default_factory=dict)
    pip: subprocess.Popen | None = None
    pip_log: object = None

    def ns(self, machine: str) -> str:
        return f"pq{self.tag}-{machine}"

    @property
    def machines(self) -> dict[str, list[str]]:
        """Machine -> its addresses (the first is its own)."""
        m = {"cam": [CAM_IP], "world": [WORLD_IP] + [api_ip(i) for i in range(len(self.robots))],
             "op": [OP_IP]}
        m.update({rid: [robot_ip(i)] for i, rid in enumerate(self.robots)})
        return m

    @property
    def users(self) -> list[str]:
        """Every service's Zenoh user (deploy/zenoh/users.example.txt), and the world's."""
        return ([f"{r}-{s}" for s in ("agent", "driver") for r in self.robots]
                + ["localization", "operator", WORLD_USER])

    @property
    def workspace(self) -> Path:
        """The boot's two directories (notes/systemd.md: outside /tmp, whatever the run directory)."""
        return Path("/var/tmp") / f"palanquin-rehearse-{self.tag}"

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
    def install(self, scenario_name: str, scheme: str, pip_args: str) -> dict:
        """``install.sh --prefix out/tree`` with its own virtual environment and the project
        installed into it by pip; this lab's fleet file, env files, calibration, Zenoh files.

        The third-party packages are hard links of this interpreter's (nothing to download, and
        the same versions as the checkout's); pip then installs the project itself from the
        checkout into the prefix (``--no-deps``; its build backend comes from the package index
        or ``pip_args``, as on a lab machine). The units run ``/opt/palanquin/venv/bin/palanquin``
        of that prefix, not the checkout."""
        tree = self.out / "tree"
        logf = self.out / "install.log"
        sh = REPO / "deploy" / "install.sh"
        # 1. the tree, its units and configuration, an empty virtual environment
        _checked(_run("bash", str(sh), "--prefix", str(tree), "--python", sys.executable, "--skip-pip",
                      check=False), "install.sh --skip-pip", logf)
        venv = tree / "opt" / "palanquin" / "venv"
        site = Path(sysconfig.get_path("purelib", vars={"base": str(venv), "platbase": str(venv)}))
        _link_dependencies(Path(sysconfig.get_path("purelib")), site)
        etc = tree / "etc" / "palanquin"
        from contract.config.fleet import load_fleet
        from contract.config.scenario import load_scenario
        from palanquin.sim_service import rendered_localization, write_camera_calibration

        base = load_scenario(scenario_name)
        batches = base.fleet.network.tx_queue_batches
        fleet_doc = {
            # the built-in fleet by name: the installed package's copy (a path into the checkout
            # would be one the services may not see: ProtectHome, PrivateTmp)
            "extends": Path(str(base.fleet.source)).stem,
            "fleet": FLEET_NAME,
            "controller": {"scheme": scheme},
            "network": {"mode": "client", "listen": [], "connect": [f"tcp/{CAM_IP}:{ROUTER_PORT}"],
                        "multicast_scouting": False},
            "camera": {"intrinsics_file": "calib/intrinsics.yaml", "floor_file": "calib/floor.yaml"},
            "driver": {"robotino_urls": {rid: f"http://{api_ip(i)}:{REST_PORT}"
                                         for i, rid in enumerate(self.robots)}},
        }
        (etc / "fleet.yaml").write_text("# the rehearsal's fleet file (palanquin rehearse)\n"
                                        + yaml.safe_dump(fleet_doc, sort_keys=False))
        # 2. install.sh again: the venv is there now; pip installs the project into it. It runs while
        # the rest is made (it writes nothing of /etc/palanquin now: every file there exists);
        # :meth:`installed` waits for it.
        self.pip_log = logf.open("a")
        self.pip = subprocess.Popen(
            ["bash", str(sh), "--prefix", str(tree), "--python", sys.executable, "--pip-args",
             f"--no-deps {pip_args}".strip()], stdout=self.pip_log, stderr=subprocess.STDOUT, text=True)
        # the scenario with this fleet file, as `palanquin sim --config` reads it on the world host
        scenario = dataclasses.replace(base, fleet=load_fleet(etc / "fleet.yaml"))
        write_camera_calibration(rendered_localization(scenario), etc / "calib")
        import zenoh

        zdir = etc / "zenoh"
        env = {"localization": ["CAMERA_SOURCE=zenoh"], "router": []}
        if not self.secure:
            rcfg = zenoh.Config.from_file(str(zdir / "router.json5"))
            _service_queues(rcfg, batches)
            (zdir / "rehearsal-router.json5").write_text(str(rcfg))
            env["router"].append("ROUTER_CONFIG=/etc/palanquin/zenoh/rehearsal-router.json5")
        else:
            # docs/deploy.md section 9, step by step: certificates, passwords, the router's file,
            # one client file per service, the env files that hand them to the units
            # (on "a laptop": the run directory's ca/; each machine gets ca.pem, its .pem and .key)
            machines = ["router", *self.robots, "cam", "operator", WORLD_USER]
            make_certificates(self.out / "ca", machines, CAM_IP)
            (etc / "tls").mkdir()
            for f in ["ca.pem"] + [f"{m}.{x}" for m in machines for x in ("pem", "key")]:
                shutil.copy(self.out / "ca" / f, etc / "tls" / f)
            self.passwords = {u: secrets.token_urlsafe(12) for u in self.users}
            (zdir / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
            rcfg = zenoh.Config.from_file(str(zdir / "router-secure.json5"))
            _service_queues(rcfg, batches)
            rehearsal_acl(rcfg)
            (zdir / "rehearsal-router-secure.json5").write_text(str(rcfg))
            env["router"].append("ROUTER_CONFIG=/etc/palanquin/zenoh/rehearsal-router-secure.json5")
            for user, pw in self.passwords.items():
                cfg = client_config(zdir / "robot-client-secure.json5", user, pw, machine_of(user),
                                    "/etc/palanquin/tls", batches)
                (zdir / f"{user}.json5").write_text(str(cfg))
            for rid in self.robots:
                env[rid] = [f"PALANQUIN_ARGS=--zenoh-config /etc/palanquin/zenoh/{rid}-agent.json5",
                            f"PALANQUIN_DRIVER_ARGS=--zenoh-config /etc/palanquin/zenoh/{rid}-driver.json5"]
            env["localization"].append(
                "PALANQUIN_ARGS=--zenoh-config /etc/palanquin/zenoh/localization.json5")
        for name, lines in env.items():
            if lines:
                (etc / f"{name}.env").write_text("".join(f"{x}\n" for x in lines))
        if self.secure:  # keys and passwords: root and the palanquin group only (chgrp at the boot)
            secret = [*(etc / "tls").glob("*.key"), zdir / "users.txt"]
            for f in secret + [zdir / f"{u}.json5" for u in self.users]:
                f.chmod(0o640)
        return {"scenario": scenario, "fleet_file": etc / "fleet.yaml", "tree": tree}

    # -- the live systemd ----------------------------------------------------------------------
    def installed(self) -> None:
        """Wait for install.sh's pip step (started by :meth:`install`); RuntimeError if it failed."""
        if self.pip is None:
            return
        rc = self.pip.wait(timeout=600)
        self.pip_log.close()
        self.pip = None
        if rc != 0:
            raise RuntimeError(f"install.sh (pip) failed (exit {rc}); see {self.out / 'install.log'}")

    def units(self, scenario, duration_s: float) -> Path:
        """The installed units plus one drop-in each, and the world's unit, in out/units."""
        units = self.out / "units"
        units.mkdir(parents=True, exist_ok=True)
        for f in (self.out / "tree" / "etc" / "systemd" / "system").glob("*.service"):
            shutil.copy(f, units / f.name)
        placement = {"palanquin-router.service": "cam", "palanquin-localization.service": "cam"}
        for rid in self.robots:
            placement[f"palanquin-agent@{rid}.service"] = rid
            placement[f"palanquin-driver@{rid}.service"] = rid
        interpreter = Path(sys.base_prefix)
        hidden = next((h for h in (Path("/root"), Path("/home"), Path("/run/user")) if under(interpreter, h)),
                      None)
        for unit, machine in placement.items():
            d = units / f"{unit}.d"
            d.mkdir(exist_ok=True)
            text = textwrap.dedent(f"""\
                # palanquin rehearse: this unit runs on machine {machine} (its network namespace).
                # Everything else is the installed unit: User={SERVICE_USER}, the installed prefix.
                [Service]
                NetworkNamespacePath=/run/netns/{self.ns(machine)}
                """)
            if hidden is not None:  # the venv's interpreter is this host's Python, under a home directory
                text += textwrap.dedent(f"""\
                    # The prefix's virtual environment runs this host's Python, {interpreter}, which
                    # ProtectHome=yes would hide: an empty {hidden} with only that directory in it.
                    ProtectHome=tmpfs
                    BindReadOnlyPaths={interpreter}
                    """)
            (d / "rehearsal.conf").write_text(text)
        hosts = ",".join(api_ip(i) for i in range(len(self.robots)))
        zenoh_arg = f"--zenoh-config /etc/palanquin/zenoh/{WORLD_USER}.json5 " if self.secure else ""
        (units / "palanquin-world.service").write_text(textwrap.dedent(f"""\
            # The rehearsal's world host: physics, the robots' REST APIs, the rendered camera. It is
            # the room, not a lab service: root, no hardening; it writes the world's run directory.
            [Unit]
            Description=palanquin rehearsal world (physics behind the Robotino REST APIs)
            [Service]
            Type=simple
            NetworkNamespacePath=/run/netns/{self.ns('world')}
            Environment=PYTHONUNBUFFERED=1
            ExecStart=/opt/palanquin/venv/bin/palanquin sim --scenario {scenario.name} \\
                --config /etc/palanquin/fleet.yaml {zenoh_arg}--world --rest-hosts {hosts} \\
                --rest-port {REST_PORT} --duration {duration_s:g} --start-timeout 180 \\
                --out {self.out / 'world'}
            """))
        return units

    def boot_script(self, units: Path) -> str:
        """notes/systemd.md's boot recipe, plus this lab's file system: the host is never touched.

        Host paths under /tmp this lab needs (the checkout, its venv, the run directory: CI may
        clone anywhere) are held on the new /run while the private /tmp is mounted, bound back at
        the same paths, and the hold is unmounted: systemd never sees the host's /tmp."""
        w = self.workspace
        ns = self.out / "ns"
        need = sorted({p for p in (REPO, Path(sys.prefix).resolve(), self.out) if under(p, HOST_TMP)})
        need = [p for p in need if not any(q != p and under(p, q) for q in need)]
        q = shlex.quote
        hold_in = "".join(f"mkdir -p {q(str(p))} && mount --rbind /run/pq-hold/"
                          f"{q(str(p.relative_to(HOST_TMP)))} {q(str(p))}\n" for p in need)
        hold = ("mkdir -p /run/pq-hold && mount --rbind /tmp /run/pq-hold  # the host's /tmp, held\n"
                if need else "")
        release = "umount -l /run/pq-hold && rmdir /run/pq-hold\n" if need else ""
        tree = self.out / "tree"
        return textwrap.dedent(f"""\
            set -e
            mount --rbind /run/netns {w}/keep          # network namespaces made BEFORE this
            mount -t tmpfs tmpfs /run
            mkdir -p /run/netns && mount --rbind {w}/keep /run/netns
            mount --bind {w}/empty /usr/lib/tmpfiles.d  # no tmpfiles rules
            mount --bind {w}/empty /etc/tmpfiles.d
            mount --bind {w}/empty /usr/lib/sysusers.d
            """) + hold + "mount -t tmpfs tmpfs /tmp\n" + hold_in + release + textwrap.dedent(f"""\
            mount -t tmpfs tmpfs /var/tmp
            mount -t tmpfs tmpfs /var/lib
            mount -t tmpfs tmpfs /var/log
            # /etc: an overlay (writes land in the run directory); the installed configuration
            mount -t overlay overlay -o lowerdir=/etc,upperdir={ns}/etc-upper,workdir={ns}/etc-work /etc
            mkdir -p /etc/palanquin && mount --bind {tree}/etc/palanquin /etc/palanquin
            mount -t tmpfs tmpfs /opt
            mkdir -p /opt/palanquin && mount --bind {tree}/opt/palanquin /opt/palanquin
            # install.sh's first step on a lab machine (it skips it with --prefix): the service user
            getent passwd {SERVICE_USER} >/dev/null || useradd --system --user-group \\
                --home-dir /var/lib/palanquin --no-create-home --shell /usr/sbin/nologin \\
                --comment "palanquin services" {SERVICE_USER}
            chgrp -R {SERVICE_USER} /etc/palanquin     # 0750 / 0640: readable by the services only
            mkdir -p /run/systemd/system && cp -r {units}/. /run/systemd/system/
            exec env container=other {SYSTEMD} --system --unit=basic.target --log-target=null
            """)

    def boot(self, units: Path) -> None:
        """systemd as PID 1 of a new PID + mount namespace (notes/systemd.md), host untouched."""
        w, ns = self.workspace, self.out / "ns"
        for d in (w / "keep", w / "empty", ns / "etc-upper", ns / "etc-work", ns / "log"):
            d.mkdir(parents=True, exist_ok=True)
        script = self.boot_script(units)
        (ns / "boot.sh").write_text(script)  # for the record: it runs from the string, not this file
        self.unshare = subprocess.Popen(
            ["unshare", "--pid", "--fork", "--mount", "--mount-proc", "--propagation", "private",
             "bash", "-c", script], stdout=(ns / "log" / "boot.out").open("w"), stderr=subprocess.STDOUT,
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
                raise RuntimeError(f"the namespace's boot failed: {(ns / 'log' / 'boot.out').read_text()}")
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
        """Every unit's journal into out/journal/<unit>.log (the journalctl calls side by side)."""
        d = self.out / "journal"
        d.mkdir(exist_ok=True)
        procs = []
        for u in units:
            fh = (d / f"{u}.log").open("w")
            argv = ["journalctl", "-u", u, "--no-pager", "-o", "short-precise"]
            procs.append((fh, subprocess.Popen(["nsenter", "-t", str(self.systemd_pid), "-m", "-p", *argv],
                                               stdout=fh, stderr=subprocess.STDOUT)))
        for fh, proc in procs:
            proc.wait(timeout=60)
            fh.close()

    def unit_states(self, units: list[str]) -> tuple[dict[str, list[str]], dict[str, dict]]:
        """Each unit's ``K=V`` state (ActiveState, Result, NRestarts, ExecMainStatus), and who each
        running unit's main process is (uid, user, the first three words of its command line),
        read in the namespace's /proc; the user name from the namespace's /etc/passwd."""
        res = self.systemctl("show", *units, "-p", "Id,ActiveState,Result,NRestarts,ExecMainStatus,MainPID",
                             check=False)
        states, pids = {}, {}
        for block in res.stdout.strip().split("\n\n"):
            kv = dict(line.split("=", 1) for line in block.splitlines() if "=" in line)
            unit, pid = kv.pop("Id", None), kv.pop("MainPID", "0")
            if unit is None:
                continue
            states[unit] = [f"{k}={v}" for k, v in kv.items()]
            if pid not in ("", "0"):
                pids[unit] = pid
        script = ("for p in " + " ".join(pids.values()) + "; do printf '%s\\t%s\\t' $p "
                  "$(awk '/^Uid:/ {print $2}' /proc/$p/status); tr '\\0' '\\t' < /proc/$p/cmdline; echo; "
                  "done")
        lines = self.nsenter("sh", "-c", script, check=False).stdout.splitlines() if pids else []
        passwd = self.out / "ns" / "etc-upper" / "passwd"
        names = {int(f[2]): f[0] for f in (line.split(":") for line in
                                           (passwd if passwd.exists() else Path("/etc/passwd")).read_text()
                                           .splitlines()) if len(f) > 2}
        by_pid = {}
        for line in lines:
            f = line.split("\t")
            if len(f) >= 3 and f[1].isdigit():
                uid = int(f[1])
                by_pid[f[0]] = {"uid": uid, "user": names.get(uid), "argv": [a for a in f[2:] if a][:3]}
        return states, {u: by_pid[pid] for u, pid in pids.items() if pid in by_pid}

    def close(self) -> None:
        if self.pip is not None:
            self.pip.kill()
            self.pip.wait()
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
        for d in ("keep", "empty"):
            try:
                (self.workspace / d).rmdir()
            except OSError:
                pass
        try:
            self.workspace.rmdir()
        except OSError:
            pass


def _link_dependencies(src: Path, dst: Path) -> None:
    """Hard-link (copy, across file systems) every installed distribution of ``src`` into the
    site-packages ``dst``, except the project itself (its editable hook and metadata)."""
    dst.mkdir(parents=True, exist_ok=True)
    for entry in src.iterdir():
        name = entry.name
        if name.startswith("__editable__") or name == "__pycache__" or (
                name.startswith("palanquin-") and name.endswith((".dist-info", ".egg-info"))):
            continue
        if (dst / name).exists():
            continue
        if subprocess.run(["cp", "-al", str(entry), str(dst)], capture_output=True).returncode != 0:
            subprocess.run(["cp", "-a", str(entry), str(dst)], check=True, capture_output=True)


def rehearse(out: Path, *, scenario_name: str = DEFAULT_SCENARIO, scheme: str = DEFAULT_SCHEME,
             duration_s: float | None = None, secure: bool = False, pip_args: str = "") -> dict:
    """Run the rehearsal; returns (and writes) ``out/summary.json``. RuntimeError on setup failure.

    ``secure``: the secure set-up of docs/deploy.md section 9 (router-secure.json5, TLS
    certificates made here, one user per service, the operator role) instead of router.json5,
    and the access-control drills. ``pip_args``: extra pip arguments of install.sh (e.g. a
    wheelhouse for the build backend on a machine without the package index)."""
    from contract.config.scenario import load_scenario

    out = out.resolve()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    base = load_scenario(scenario_name)
    duration_s = duration_s or DEFAULT_DURATION_S
    lab = Lab(out, list(base.fleet.ids), secure=secure)
    summary: dict = {"scenario": scenario_name, "scheme": scheme, "secure": secure, "robots": lab.robots,
                     "machines": lab.machines, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    all_units = ["palanquin-router.service", "palanquin-localization.service", "palanquin-world.service"]
    all_units += [f"palanquin-{s}@{r}.service" for r in lab.robots for s in ("driver", "agent")]
    try:
        t0 = time.monotonic()
        inst = lab.install(scenario_name, scheme, pip_args)  # its pip step runs on meanwhile
        lab.make_network()  # before the boot (notes/systemd.md)
        units = lab.units(inst["scenario"], duration_s)
        t1 = time.monotonic()
        lab.boot(units)
        summary["boot_s"] = time.monotonic() - t1
        lab.installed()
        summary["install_s"] = time.monotonic() - t0  # install.sh twice, the lab's files, the boot
        tree = inst["tree"]
        state = {"systemd_pid": lab.systemd_pid, "fleet_file": str(inst["fleet_file"]), "out": str(out),
                 "robots": lab.robots, "ns": {m: lab.ns(m) for m in lab.machines},
                 "mission": [list(map(float, p)) for p in inst["scenario"].reference.mission_m],
                 "duration_s": duration_s, "secure": secure, "passwords": lab.passwords,
                 "tls_dir": str(tree / "etc" / "palanquin" / "tls"),
                 "client_template": str(tree / "etc" / "palanquin" / "zenoh" / "robot-client-secure.json5"),
                 "tx_queue_batches": inst["scenario"].fleet.network.tx_queue_batches}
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
        summary["units"], summary["processes"] = lab.unit_states(all_units)
        lab.journals(all_units)
        posts = out / "world" / "rest_posts.json"
        if posts.exists() and "t_stop_monotonic" in summary:
            timeline_figure(json.loads(posts.read_text()), summary, out / "rehearsal.png")
    finally:
        lab.close()
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def verdict(run: dict, *, timing: bool = True) -> list[str]:
    """What the rehearsal did not show (empty: the lab passed): the acceptance checks of
    docs/deploy.md section 7 on a summary of :func:`rehearse`. ``timing``: also the stop's bound
    (every robot at zero within :data:`STOP_WITHIN_S`), a figure of the machine's load."""
    units = {u: dict(kv.split("=", 1) for kv in v) for u, v in run.get("units", {}).items()}
    plate = (run.get("world") or {}).get("plate")
    checks = [
        ("every service's unit is active", bool(units) and all(
            p.get("ActiveState") == "active" for u, p in units.items() if u != "palanquin-world.service")),
        ("every service runs as the palanquin user from /opt/palanquin", bool(run.get("processes")) and all(
            p["user"] == SERVICE_USER and p["argv"][:1] == ["/opt/palanquin/venv/bin/python"]
            for p in run["processes"].values())),
        ("every agent stepped", run.get("first_step_all_agents") is True),
        ("palanquin doctor on the first robot: all well", run.get("doctor_exit") == 0),
        ("the operator's mission was confirmed and the agents drove", run.get("mission_exit") == 0
         and run.get("agents_driving_after_mission") is True),
        ("the watchdog killed the stalled agent and systemd restarted it",
         run.get("watchdog_restarted") is True and run.get("watchdog_agent_back") is True),
        ("the formation drove again after the restart", run.get("formation_recovered") is True),
        ("the stop met a driven formation and held every robot at exact zero until the release",
         bool(run.get("driven_before_stop")) and all(run["driven_before_stop"].values())
         and all((run.get("zero_while_stopped") or {"": False}).values())
         and all(v is not None for v in (run.get("stop_latency_s") or {"": None}).values())),
        ("resume did not lift the stop; release did and every robot drove again",
         run.get("resume_while_stopped_exit") == 1 and run.get("release_exit") == 0
         and all((run.get("moving_after_release") or {"": False}).values())),
        ("the formation arrived (camera PC's pose frames)", run.get("arrived") is True),
    ]
    if plate is not None:
        checks.append(("the plate was delivered, never dropped", bool(plate.get("delivered"))
                       and not plate.get("dropped")))
    if run.get("secure"):
        acl = run.get("acl") or {}
        checks += [
            ("r1's certificate with r2-agent's password published nothing of r2's",
             acl.get("impostor_session") is True and acl.get("impostor_probe_heard") is True
             and acl.get("impostor_cmd_heard") == 0 and acl.get("genuine_cmd_heard", 0) > 0),
            ("r1's certificate with the operator's password stopped nobody",
             acl.get("impostor_stop_exit") == 1
             and all((acl.get("driven_after_impostor_stop") or {"": False}).values())),
        ]
    if timing:  # the latency of the robots that were moving at the stop's instant
        moving = run.get("moving_before_stop") or {}
        lat = [v for r, v in (run.get("stop_latency_s") or {}).items() if moving.get(r) and v is not None]
        checks.append((f"every robot moving at the stop at zero within {1e3 * STOP_WITHIN_S:.0f} ms (and "
                       "at least one was moving)", bool(lat) and max(lat) < STOP_WITHIN_S))
    return [name for name, ok in checks if not ok]


def timeline_figure(posts: dict[str, list[list[float]]], run: dict, path: Path) -> None:
    """The rehearsal at a glance: each robot's commanded speed as its REST API received it, with
    the operator's and the drills' moments (top), and the latched stop up close (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t0 = min(r[0] for rows in posts.values() for r in rows)
    fig, (ax, zoom) = plt.subplots(2, 1, figsize=(9, 6.5), gridspec_kw={"height_ratios": [3, 2]})

    def t(key: str) -> float | None:
        v = run.get(key)
        return None if v is None or not np.isfinite(v) else float(v) - t0

    spans = [("t_drill_monotonic", "t_back_monotonic", "tab:orange",
              "watchdog drill: agent stalled, killed, restarted"),
             ("t_back_monotonic", "t_recovered_monotonic", "tab:olive", "restarted agent back: until every "
              "agent drives"),
             ("t_stop_monotonic", "t_release_monotonic", "tab:red", "latched stop")]
    for a, b, colour, label in spans:
        if t(a) is not None and t(b) is not None:
            ax.axvspan(t(a), t(b), color=colour, alpha=0.15, label=label)
    mission = (("t_mission_published_monotonic", "k--", "operator: mission published")
               if t("t_mission_published_monotonic") is not None else
               ("t_mission_monotonic", "k--", "operator: mission confirmed"))
    for key, style, label in (mission, ("t_arrived_monotonic", "g--", "arrived (camera PC's pose frames)")):
        if t(key) is not None:
            ax.axvline(t(key), color=style[0], ls="--", lw=1, label=label)
    acl = run.get("acl") or {}
    if acl.get("t_impostor_stop_monotonic") is not None:
        ax.axvline(acl["t_impostor_stop_monotonic"] - t0, color="tab:purple", ls=":", lw=1.5,
                   label="r1's certificate as the operator: stop (refused)")
    t_stop = t("t_stop_monotonic")
    for rid, rows in posts.items():
        a = np.asarray(rows, dtype=float).reshape(-1, 4)
        speed = np.hypot(a[:, 1], a[:, 2])
        ax.step(a[:, 0] - t0, speed, where="post", lw=1, label=rid)
        if t_stop is not None:
            lat = (run.get("stop_latency_s") or {}).get(rid)
            zoom.step(1e3 * (a[:, 0] - t0 - t_stop), speed, where="post", marker=".", ms=4,
                      label=f"{rid}: {1e3 * lat:.0f} ms" if lat is not None else rid)
    ax.set(xlabel="t [s] (from the first REST POST)", ylabel="POSTed speed [m/s]",
           title=f"palanquin rehearse: {run.get('scenario')} ({len(posts)} robots, "
                 f"{'secure' if run.get('secure') else 'plain'} set-up)")
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    zoom.axvline(0.0, color="tab:red", lw=1)
    zoom.set(xlim=(-400, 800), xlabel="t - the operator's stop publication [ms]", ylabel="POSTed speed [m/s]",
             title="the latched stop: each robot's first exact-zero POST (latency in the legend)")
    zoom.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stop_figures(posts: dict[str, list[list[float]]], t_stop: float, t_release: float,
                 driven_window_s: float = 1.0) -> dict:
    """From every robot's REST POSTs ``[t, vx, vy, omega]`` (monotonic clock): the stop latency
    (publication of the stop -> the first exact-zero POST), whether every POST from then until
    the release was zero, whether the robot was driven again after the release, and whether it
    was being driven at the stop (its last POST before it not zero: else its latency means
    nothing) or within ``driven_window_s`` before it (an agent may hold its robot for a step on a
    late plan)."""
    import numpy as np

    lat, held, moving, before, driven = {}, {}, {}, {}, {}
    for rid, rows in posts.items():
        a = np.array(rows, dtype=float).reshape(-1, 4)
        prior = a[a[:, 0] < t_stop]
        before[rid] = bool(len(prior) and np.any(prior[-1, 1:] != 0.0))
        recent = prior[prior[:, 0] >= t_stop - driven_window_s]
        driven[rid] = bool(np.any(recent[:, 1:] != 0.0))
        zero = a[(a[:, 0] >= t_stop) & np.all(a[:, 1:] == 0.0, axis=1)]
        if not len(zero):
            lat[rid], held[rid] = None, False
        else:
            lat[rid] = float(zero[0, 0] - t_stop)
            during = a[(a[:, 0] >= zero[0, 0]) & (a[:, 0] < t_release)]
            held[rid] = bool(np.all(during[:, 1:] == 0.0))
        moving[rid] = bool(np.any(a[a[:, 0] > t_release][:, 1:] != 0.0))
    return {"stop_latency_s": lat, "zero_while_stopped": held, "moving_after_release": moving,
            "moving_before_stop": before, "driven_before_stop": driven}


# -- the operator's part, run inside the operator's namespace --------------------------------------
def operate(state_file: Path) -> int:
    """Measure and drive the rehearsal from the operator's machine; writes out/operate.json.

    The operator's commands and the doctor are the installed ``palanquin`` of the prefix, run on
    their machine (its network namespace) with the installed files (the namespace's /etc); this
    process only watches (telemetry, pose frames) as the operator would with ``status --watch``."""
    import numpy as np
    import zenoh

    from contract import keys
    from contract.config.fleet import load_fleet
    from contract.messages import PoseFrame, Telemetry
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    st = json.loads(state_file.read_text())
    out = Path(st["out"])
    fleet = load_fleet(st["fleet_file"])
    pid = str(st["systemd_pid"])
    secure = bool(st["secure"])
    figures: dict = {}
    installed = "/opt/palanquin/venv/bin/palanquin"
    fleet_args = ["--config", "/etc/palanquin/fleet.yaml"]
    as_operator = ["--zenoh-config", "/etc/palanquin/zenoh/operator.json5"] if secure else []

    def on_argv(machine: str, *argv: str) -> list[str]:
        """``argv`` on ``machine``: the systemd namespace's files, that machine's network."""
        return ["nsenter", "-t", pid, "-m", "-p", "--", "ip", "netns", "exec", st["ns"][machine], *argv]

    def on(machine: str, *argv: str) -> subprocess.CompletedProcess:
        return _run(*on_argv(machine, *argv), check=False)

    def systemctl(*argv: str) -> subprocess.CompletedProcess:
        return _run("nsenter", "-t", pid, "-m", "-p", "systemctl", *argv, check=False)

    issued: dict[str, float] = {}  # verb -> when it was published, on this machine's monotonic clock

    def operator(*verb: str, identity: list[str] = as_operator, timeout_s: float | None = None) -> int:
        extra = [] if timeout_s is None else ["--timeout-s", f"{timeout_s:g}"]
        res = on("op", installed, "operator", *fleet_args, *identity, *extra, *verb)
        log.info("operator %s: %s%s", " ".join(verb), res.stdout.strip(), res.stderr.strip())
        if "revision " in res.stdout:  # the revision is the operator's clock at publication [ns]
            rev = int(res.stdout.split("revision ")[1].split(",")[0])
            issued[verb[0]] = rev * 1e-9 - (time.time() - time.monotonic())
        return res.returncode

    def session_as(user: str, machine: str):
        """A Zenoh configuration of the secure set-up: ``machine``'s certificate, ``user``'s password."""
        cfg = client_config(Path(st["client_template"]), user, st["passwords"][user], machine, st["tls_dir"],
                            st["tx_queue_batches"])
        cfg.insert_json5("connect/timeout_ms", "10000")
        cfg.insert_json5("connect/exit_on_failure", "true")
        return cfg

    decoder = Decoder.for_fleet(fleet)
    if secure:
        bus = ZenohBus(zenoh.open(session_as("operator", "operator")), decoder, owns_session=True,
                       queue_depth=fleet.network.queue_depth, hot_reliability=fleet.network.hot_reliability)
    else:
        bus = ZenohBus.open(fleet.network, decoder)
    tel = bus.subscribe(keys.robot(fleet.name, "*", "telemetry"), depth=4096)
    poses = bus.subscribe(keys.pose(fleet.name), latest_only=True)
    heard: list[tuple[float, float, Telemetry]] = []  # (wall, monotonic, telemetry)

    def pump(until_s: float) -> None:
        """Take the telemetry heard so far, each stamped when it arrived (Zenoh's thread stamps it:
        right also for what arrived while this process waited for a command)."""
        while time.monotonic() < until_s:
            bus.wait([tel], min(until_s, time.monotonic() + 0.1))
            offset = time.time() - time.monotonic()
            heard.extend((r.recv_time_s, r.recv_time_s - offset, r.msg) for r in tel.take()
                         if isinstance(r.msg, Telemetry))

    def wait_until(cond, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            pump(min(end, time.monotonic() + 0.2))
        return cond()

    def acl_sessions() -> dict:
        """Robot r1's machine (its certificate) logs in as r2's agent (r2-agent's own password) and
        publishes on r2's command key; then r2's machine does the same with the same user. The
        operator hears everything the router forwards: the first must never arrive, the second
        must. Each attempt ends with a probe (allowed to everyone) on the same session: once it
        is heard, anything published before it on that session would have been heard too."""
        victim = fleet.ids[1 % fleet.n]
        key, mark = keys.cmd(fleet.name, victim), keys.probe_ping(fleet.name, "acl-drill")
        got: list[bytes] = []
        subs = [bus.session.declare_subscriber(k, lambda s: got.append(bytes(s.payload.to_bytes())))
                for k in (key, mark)]
        result = {"victim": victim}
        try:
            for name, machine in (("impostor", fleet.ids[0]), ("genuine", victim)):
                tag = f"{name}-{secrets.token_hex(4)}".encode()
                try:
                    with zenoh.open(session_as(f"{victim}-agent", machine)) as s:
                        result[f"{name}_session"] = True
                        for _ in range(3):
                            s.put(key, tag)
                        s.put(mark, tag + b"/done")
                        heard_mark = wait_until(lambda t=tag: t + b"/done" in got, 10.0)
                except zenoh.ZError as exc:
                    result[f"{name}_session"], heard_mark = str(exc), False
                result[f"{name}_probe_heard"] = heard_mark
                result[f"{name}_cmd_heard"] = got.count(tag)
        finally:
            for sub in subs:
                sub.undeclare()
        return result

    def impostor_stop() -> subprocess.Popen:
        """The operator's role: r1's certificate with the operator's password sends a stop (it must
        not be confirmed, and nobody may stop). Runs on while the watchdog drill goes on."""
        impostor = out / "impostor-r1-as-operator.json5"
        impostor.write_text(str(client_config(
            Path(st["client_template"]), "operator", st["passwords"]["operator"], fleet.ids[0],
            "/etc/palanquin/tls", st["tx_queue_batches"])))
        return subprocess.Popen(on_argv("op", installed, "operator", *fleet_args, "--zenoh-config",
                                        str(impostor), "--timeout-s", "2", "stop"),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    try:
        n = fleet.n
        checked = [0.0]

        def stepping_or_failed() -> bool:
            if len({t.robot for _, _, t in heard}) == n:
                return True
            if time.monotonic() - checked[0] > 2.0:  # a unit that failed for good: no use waiting
                checked[0] = time.monotonic()
                failed = systemctl("list-units", "--state=failed", "--plain", "--no-legend", "palanquin*")
                figures["failed_units"] = [line.split()[0] for line in failed.stdout.splitlines() if line]
                return bool(figures["failed_units"])
            return False

        wait_until(stepping_or_failed, 180.0)
        ok = len({t.robot for _, _, t in heard}) == n
        figures["first_step_all_agents"] = ok
        if not ok:
            raise RuntimeError(f"not every agent stepped; failed units: {figures.get('failed_units')}")
        if ok:
            firsts = {}
            for w, _, t in heard:
                firsts.setdefault(t.robot, w)
            figures["start_to_first_step_s"] = max(firsts.values()) - st["t_start_wall"]
        r1 = fleet.ids[0]
        as_r1 = ["--zenoh-config", f"/etc/palanquin/zenoh/{r1}-agent.json5"] if secure else []
        # the doctor on r1 (it takes a few seconds: clock probes) while the mission goes out
        doctor = subprocess.Popen(on_argv(r1, installed, "doctor", *fleet_args, *as_r1, "--robot", r1),
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        wp = out / "mission.yaml"
        wp.write_text(yaml.safe_dump({"waypoints": st["mission"]}))
        figures["mission_exit"] = operator("mission", "--file", str(wp))
        t_mission = time.monotonic()
        figures["t_mission_monotonic"] = t_mission  # the command returned: published and confirmed
        figures["t_mission_published_monotonic"] = issued.get("mission")
        moving = wait_until(lambda: any(not t.stopped and m > t_mission for _, m, t in heard), 20.0)
        figures["agents_driving_after_mission"] = moving
        figures["agent_status"] = {  # systemd's STATUS= line of each agent: why it holds, if it does
            rid: systemctl("show", f"palanquin-agent@{rid}.service", "-p", "StatusText",
                           "--value").stdout.strip() for rid in fleet.ids}
        pump(time.monotonic() + 2.0)
        # the watchdog drill on the second robot's agent
        victim = fleet.ids[1 % n]
        t_drill = time.monotonic()
        figures["t_drill_monotonic"] = t_drill
        systemctl("kill", "-s", "SIGUSR1", f"palanquin-agent@{victim}.service")
        unit = f"palanquin-agent@{victim}.service"
        if secure:  # the access-control drills while the watchdog does its work
            acl: dict = {"t_impostor_stop_monotonic": time.monotonic()}
            imp = impostor_stop()
            acl.update(acl_sessions())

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
            figures["t_back_monotonic"] = t_back
        if secure:
            said, _ = imp.communicate(timeout=60)
            acl["impostor_stop_exit"], acl["impostor_stop_said"] = imp.returncode, said.strip()
            figures["acl"] = acl

        # the formation recovers: every agent drives again (its last few steps not holding), so
        # the stop below meets moving robots
        def driving(since: float) -> bool:
            last = {i: [t.stopped for _, m, t in heard if t.robot == i and m > since][-RECOVERED_STEPS:]
                    for i in range(n)}
            return all(len(v) == RECOVERED_STEPS and not any(v) for v in last.values())

        def driven_before(t_s: float) -> bool:  # every agent drove (did not hold) just before t_s
            return all(any(t.robot == i and not t.stopped and t_s - 0.8 <= m < t_s for _, m, t in heard)
                       for i in range(n))

        figures["formation_recovered"] = back and wait_until(lambda: driving(t_back), 60.0)
        if figures["formation_recovered"]:
            figures["t_recovered_monotonic"] = time.monotonic()
            figures["formation_recovery_s"] = figures["t_recovered_monotonic"] - t_drill
        # the latched stop and its release (times: when the operator published them). The stop must
        # meet a driving formation; on a loaded machine the agents may hold their robots at that
        # instant (a late plan, a stale pose): then the drill did not happen, and it is done again
        # once the formation drives (at most STOP_ATTEMPTS times; summary: stop_attempts).
        for attempt in range(1, STOP_ATTEMPTS + 1):
            figures["stop_exit"], figures["stop_attempts"] = operator("stop"), attempt
            pump(time.monotonic() + 0.3)  # what the agents said just before it, in hand
            if attempt == STOP_ATTEMPTS or driven_before(issued.get("stop", float("nan"))):
                break
            log.info("stop attempt %d met a held formation: release, wait until it drives, again", attempt)
            operator("release")
            t_lifted = issued.get("release", time.monotonic())
            wait_until(lambda since=t_lifted: driving(since), 30.0)
        figures["resume_while_stopped_exit"] = operator("resume")  # ~2 s: the stop holds meanwhile
        figures["release_exit"] = operator("release")
        t_stop, t_release = issued.get("stop", float("nan")), issued.get("release", float("nan"))
        figures["t_stop_monotonic"], figures["t_release_monotonic"] = t_stop, t_release
        report, _ = doctor.communicate(timeout=120)
        (out / "doctor.txt").write_text(report)
        figures["doctor_exit"] = doctor.returncode
        argv = on_argv("op", installed, "operator", *fleet_args, *as_operator, "status", "--json")
        status = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
        figures["t_arrived_monotonic"] = time.monotonic()
        (out / "status.json").write_text(status.communicate(timeout=60)[0])  # taken while they drove
        systemctl("stop", "palanquin-world.service")
        figures["telemetry"] = [{"robot": t.robot, "k": t.k, "stopped": t.stopped, "t_monotonic": m}
                                for _, m, t in heard]
        posts_file = out / "world" / "rest_posts.json"
        if posts_file.exists():
            posts = json.loads(posts_file.read_text())
            figures.update(stop_figures(posts, t_stop, t_release))
            if secure:  # driven on after the refused stop, until the operator's own
                t0 = figures["acl"]["t_impostor_stop_monotonic"]
                figures["acl"]["driven_after_impostor_stop"] = {
                    rid: any(t0 + 0.5 <= r[0] < t_stop and any(v != 0.0 for v in r[1:]) for r in rows)
                    for rid, rows in posts.items()}
    finally:
        bus.close()
        (out / "operate.json").write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sys.exit(operate(Path(sys.argv[1])))
