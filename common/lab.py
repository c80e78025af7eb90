"""A lab's identities: a private CA, a certificate per process, and the router's access control.

``mimics lab init`` writes, for stations ``bed1, bed2, …``::

    DIR/ca.pem                      the lab's CA certificate (public)
    DIR/private/ca-key.pem          its key: signs new identities; keep it off the lab network
    DIR/router/router.json5         the router's zenoh config: TLS only, mutual TLS, ACL
    DIR/router/router.pem, router-key.pem
    DIR/<station>/<role>.json5      one client config per process of that station
    DIR/<station>/<role>.pem, <role>-key.pem
    DIR/admin/admin.json5 …         reads every station, asks their figures; commands none

A process proves who it is with its certificate (mutual TLS; the certificate's common
name is ``<station>.<role>``), and the router's access control (default deny) lets each
identity do exactly what its role needs, on its own station's keys only:

- a *service* role publishes its declared outputs, subscribes to its declared inputs,
  serves its ``control/``, ``stats/`` (and ``info/`` for devices) queryables and its own
  health token, and watches the station's health tokens;
- ``operator`` publishes ``command/difficulty`` and ``command/assistance`` (the
  ``manual`` controller, assistance modes), reads the station, and asks any of its
  queryables (``control/``: switching the controller is an operator's act);
- ``up`` watches the station's health tokens (``mimics up`` starting the services).

So the bridge alone publishes ``game/events``; ``command/difficulty`` comes only from the
estimator, the RL agent and the operator; nothing of one station can reach another's keys,
not even through a wildcard subscription (the router sends nobody a ``put`` on keys
outside their rights). What the access control cannot see is a message's content: an
authorised publisher of ``command/difficulty`` could still write another controller's
``source``, which the bridge then ignores unless that controller is the active one.

Rights are given as plain :class:`Rights` (relative key expressions); ``services/cli.py``
derives each service's from its declared ports. No secret lands in a tracked file: keys
are written with mode 0600 under a directory of mode 0700, and :func:`check_private`
refuses key files that others can read.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from common.keys import KEY_TABLE, check_name, template_expr

__all__ = [
    "ADMIN",
    "Rights",
    "acl_rules",
    "check_private",
    "client_config",
    "common_name",
    "init_lab",
    "router_config",
]

ADMIN = "admin"  # the lab-wide identity (``mimics status --all``), CN "lab.admin"
_LAB = "lab"

_READ = ("declare_subscriber",)
_SERVE = ("declare_queryable",)
_WATCH = ("declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Rights:
    """What one role may do, in key expressions relative to ``<prefix>/<station>/``."""

    puts: tuple[str, ...] = ()
    reads: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    asks: tuple[str, ...] = ()
    token: str = ""  # its own health token's name ("" = none)


def common_name(station: str, role: str) -> str:
    """The certificate common name of ``role`` at ``station`` (``bed1.rl_agent``)."""
    return f"{station}.{role}"


def acl_rules(
    prefix: str, stations: Iterable[str], roles: Mapping[str, Rights]
) -> dict[str, object]:
    """The router's ``access_control`` section: default deny, one subject per identity.

    A message passes the router twice: *ingress* from its sender, *egress* to each
    receiver. A publication needs the sender's ingress ``put`` and the reader's egress
    ``put``; a query the asker's ingress ``query`` and the server's egress ``query``,
    and the reply the reverse (``reply``); a health token the owner's ingress and the
    watcher's egress ``liveliness_token``. Declarations travel too: a publisher that is
    not told of a subscriber (egress ``declare_subscriber``) sends nothing, and an asker
    needs egress ``declare_queryable`` likewise (checked on zenoh 1.10).
    """
    rules: list[dict[str, object]] = []
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []

    def rule(rid: str, messages: tuple[str, ...], flow: str, keys: list[str]) -> str:
        rules.append(
            {
                "id": rid,
                "messages": list(messages),
                "flows": [flow],
                "permission": "allow",
                "key_exprs": keys,
            }
        )
        return rid

    def grant(subject: str, cn: str, by: list[tuple[tuple[str, ...], str, list[str]]]) -> None:
        ids = [
            rule(f"{subject}/{i}", msgs, flow, keys)
            for i, (msgs, flow, keys) in enumerate(by)
            if keys
        ]
        subjects.append({"id": subject, "cert_common_names": [cn]})
        policies.append({"rules": ids, "subjects": [subject]})

    for station in stations:
        check_name(station, "station")
        root = f"{prefix}/{station}"
        for role, r in roles.items():
            check_name(role, "role")
            k = [f"{root}/{x}" for x in r.puts]
            sub = [f"{root}/{x}" for x in r.reads]
            srv = [f"{root}/{x}" for x in r.serves]
            ask = [f"{root}/{x}" for x in r.asks]
            tok = [f"{root}/health/{r.token}"] if r.token else []
            health = [f"{root}/health/**"]  # every role may see who is alive
            grant(
                f"{station}.{role}",
                common_name(station, role),
                [
                    (("put",), "ingress", k),
                    # a publisher that is not told of its readers sends nothing; readers
                    # may subscribe with wildcards (the recorder: <station>/**, the
                    # admin: <prefix>/**), so it hears of every subscription: only the
                    # egress put decides who gets what
                    (_READ, "egress", [f"{prefix}/**"] if k else []),
                    (_READ, "ingress", sub),
                    (("put",), "egress", sub),
                    (_SERVE, "ingress", srv),
                    (("query",), "egress", srv),
                    (("reply",), "ingress", srv),
                    (("query",), "ingress", ask),
                    (("reply",), "egress", ask),
                    (_SERVE, "egress", ask),  # likewise an asker hears of the queryables
                    (("liveliness_token",), "ingress", tok),
                    (_WATCH, "ingress", health),
                    (("liveliness_token", "reply"), "egress", health),
                ],
            )
    everything = [f"{prefix}/**"]
    grant(
        f"{_LAB}.{ADMIN}",
        f"{_LAB}.{ADMIN}",
        [
            (_READ, "ingress", everything),
            (("put",), "egress", everything),
            (("query",), "ingress", [f"{prefix}/*/stats/**", f"{prefix}/*/info/**"]),
            (("reply",), "egress", [f"{prefix}/*/stats/**", f"{prefix}/*/info/**"]),
            (_SERVE, "egress", [f"{prefix}/*/stats/**", f"{prefix}/*/info/**"]),
            (_WATCH, "ingress", [f"{prefix}/*/health/**"]),
            (("liveliness_token", "reply"), "egress", [f"{prefix}/*/health/**"]),
        ],
    )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


#: the router's queue for each class of key, whatever priority the publisher asked for: a
#: flood on one class cannot crowd out another. Measured (a client flooding sim/subject with
#: ~390 000 puts of 2 kB in 5 s, raw/physio at 50 Hz beside it): 3, 3 and 14 of ~175
#: raw/physio chunks lost without it, none with it
PRIORITY = {"event": "interactive_high", "stream": "data_high", "simulation": "data"}
SIMULATION_KEYS = ("sim/subject",)
#: puts a second one client may send on the virtual subject's key (zenoh's downsampling,
#: per client link): the simulated game sends ~3 a second of the station clock, 18 at a
#: clock 6x real time; a client flooding it cost the station's real streams chunks on
#: the multi-host rig (the recorder and the simulated devices read it), priority or not
SIMULATION_MAX_HZ = 200.0


def traffic_rules(prefix: str) -> dict[str, object]:
    """The router's ``qos`` overwrite: the priority of each key class, set at ingress.

    zenoh's ``downsampling`` (at most one put per ``1/freq`` and client link) only caps
    the virtual subject's key (:data:`SIMULATION_MAX_HZ`): elsewhere it would drop real
    bursts (a period's end, its answer and its decision leave the bridge within a
    millisecond; a device catching up sends chunks back to back).
    """
    classes: dict[str, list[str]] = {}
    for row in KEY_TABLE:
        if row.delivery not in ("event", "stream"):
            continue
        kind = "simulation" if row.pattern in SIMULATION_KEYS else row.delivery
        expr = f"{prefix}/*/" + template_expr(row.pattern)
        classes.setdefault(kind, []).append(expr)
    qos = [
        {
            "id": f"priority-{kind}",
            "messages": ["put"],
            "key_exprs": exprs,
            "overwrite": {"priority": PRIORITY[kind]},
            "flows": ["ingress"],
        }
        for kind, exprs in classes.items()
    ]
    cap = {
        "id": "cap-simulation",
        "flows": ["ingress"],
        "messages": ["put"],
        "rules": [{"key_expr": e, "freq": SIMULATION_MAX_HZ} for e in classes["simulation"]],
    }
    return {"qos": {"network": qos}, "downsampling": [cap]}


def router_config(
    listen: Iterable[str],
    ca: Path,
    cert: Path,
    key: Path,
    access_control: Mapping[str, object],
    traffic: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """The router's zenoh config: TLS only, client certificates required, the ACL, and the
    traffic rules (:func:`traffic_rules`)."""
    return {
        **dict(traffic or {}),
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "listen_certificate": str(cert),
                    "listen_private_key": str(key),
                    "root_ca_certificate": str(ca),
                    "enable_mtls": True,
                },
            }
        },
        "access_control": dict(access_control),
    }


def client_config(connect: Iterable[str], ca: Path, cert: Path, key: Path) -> dict[str, object]:
    """One identity's zenoh config: a client of the router, with its certificate."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(ca),
                    "enable_mtls": True,
                    "connect_certificate": str(cert),
                    "connect_private_key": str(key),
                },
            }
        },
    }


def check_private(path: str | Path) -> None:
    """Raise ValueError if a private key file can be read by anyone but its owner."""
    mode = Path(path).stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(
            f"{path}: a private key readable by others (mode {stat.S_IMODE(mode):04o}); "
            f"chmod 600 {path}"
        )


# -- certificates (openssl) ---------------------------------------------------------------


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise RuntimeError("openssl is not installed (apt install openssl)")
    out = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {out.stderr.strip()[-400:]}")


def _private(path: Path) -> None:
    os.chmod(path, 0o600)


def _make_ca(dir_: Path, days: int) -> tuple[Path, Path]:
    private = dir_ / "private"
    private.mkdir(mode=0o700, exist_ok=True)
    ca, key = dir_ / "ca.pem", private / "ca-key.pem"
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-days",
        str(days),
        "-subj",
        "/CN=mimics lab CA",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        "-keyout",
        str(key),
        "-out",
        str(ca),
        cwd=dir_,
    )
    _private(key)
    return ca, key


def _issue(
    ca: Path,
    ca_key: Path,
    out_dir: Path,
    name: str,
    cn: str,
    days: int,
    *,
    server_names: Iterable[str] = (),
) -> tuple[Path, Path]:
    """A certificate for ``cn`` signed by the CA: ``name.pem`` and ``name-key.pem``."""
    cert, key = out_dir / f"{name}.pem", out_dir / f"{name}-key.pem"
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        _openssl(
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-subj",
            f"/CN={cn}",
            "-keyout",
            str(key),
            "-out",
            str(csr),
            cwd=out_dir,
        )
        _private(key)
        lines = [
            "basicConstraints=critical,CA:FALSE",
            "keyUsage=critical,digitalSignature,keyEncipherment",
        ]
        names = list(server_names)
        if names:
            alt = ",".join(f"IP:{n}" if _is_ip(n) else f"DNS:{n}" for n in names)
            lines += ["extendedKeyUsage=serverAuth", f"subjectAltName={alt}"]
        else:
            lines.append("extendedKeyUsage=clientAuth")
        ext.write_text("\n".join(lines) + "\n")
        _openssl(
            "x509",
            "-req",
            "-in",
            str(csr),
            "-CA",
            str(ca),
            "-CAkey",
            str(ca_key),
            "-CAcreateserial",
            "-CAserial",
            str(Path(tmp) / "ca.srl"),
            "-days",
            str(days),
            "-extfile",
            str(ext),
            "-out",
            str(cert),
            cwd=out_dir,
        )
    return cert, key


def _is_ip(text: str) -> bool:
    import ipaddress

    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _write_json5(path: Path, header: str, data: Mapping[str, object]) -> None:
    # JSON is JSON5; the header says what the file is for
    path.write_text(
        "".join(f"// {line}\n" for line in header.splitlines()) + json.dumps(data, indent=2) + "\n"
    )


def init_lab(
    dir_: str | Path,
    stations: Iterable[str],
    roles: Mapping[str, Rights],
    *,
    router_hosts: Iterable[str],
    port: int = 7447,
    prefix: str = "mimics",
    install_dir: str | Path | None = None,
    days: int = 825,
    listen: str | None = None,
) -> dict[str, object]:
    """Write the lab's CA, certificates and configs to ``dir_`` (which must not exist yet).

    ``router_hosts`` are the names and addresses the router is reached by (its certificate
    names them; clients connect to the first). ``install_dir`` is where ``dir_`` will be on
    the lab's machines (paths in the configs point there; default: ``dir_`` itself).
    Returns a summary: the files written per identity.
    """
    out = Path(dir_).resolve()
    hosts = list(router_hosts)
    stations = list(stations)
    if not hosts:
        raise ValueError("give the router's host name or address (--router-host)")
    if not stations:
        raise ValueError("give at least one station (--stations bed1,bed2)")
    for s in stations:
        check_name(s, "station")
    if len(set(stations)) != len(stations):
        raise ValueError(f"stations repeat: {stations}")
    if out.exists():
        raise ValueError(f"{out} exists: choose a new directory (identities are not reissued)")
    there = Path(install_dir) if install_dir else out
    out.mkdir(mode=0o700, parents=True)
    ca, ca_key = _make_ca(out, days)
    connect = [f"tls/{hosts[0]}:{port}"]
    written: dict[str, object] = {}

    router_dir = out / "router"
    router_dir.mkdir(mode=0o700)
    cert, key = _issue(ca, ca_key, router_dir, "router", "router", days, server_names=hosts)
    acl = acl_rules(prefix, stations, roles)
    _write_json5(
        router_dir / "router.json5",
        "The lab's router: TLS only, client certificates from the lab's CA, default-deny\n"
        "access control per identity (written by `mimics lab init`; do not edit by hand:\n"
        "run it again for a new lab). Start it with: mimics router --zenoh-config THIS",
        router_config(
            [listen or f"tls/0.0.0.0:{port}"],
            there / "ca.pem",
            there / "router" / cert.name,
            there / "router" / key.name,
            acl,
            traffic_rules(prefix),
        ),
    )
    written["router"] = str(router_dir)

    def identity(folder: Path, role: str, cn: str) -> None:
        cert, key = _issue(ca, ca_key, folder, role, cn, days)
        rel = there / folder.name
        _write_json5(
            folder / f"{role}.json5",
            f"Identity {cn} (written by `mimics lab init`). Use it with\n"
            f'--set zenoh.config_file="{rel / (role + ".json5")}"',
            client_config(connect, there / "ca.pem", rel / cert.name, rel / key.name),
        )

    for station in stations:
        folder = out / station
        folder.mkdir(mode=0o700)
        for role in roles:
            identity(folder, role, common_name(station, role))
        written[station] = sorted(roles)
    admin = out / ADMIN
    admin.mkdir(mode=0o700)
    identity(admin, ADMIN, f"{_LAB}.{ADMIN}")
    written[ADMIN] = [ADMIN]
    return {"dir": str(out), "connect": connect, "identities": written, "rules": len(acl["rules"])}  # type: ignore[arg-type]
