"""Secure mode (``--secure DIR``): mutual TLS with the fleet's certificates, and a
router whose access control decides by certificate common name who may speak.

Every process checks its own certificate first (:func:`agent.runtime.certs.load_identity`)
and refuses to start, in one line, if it is missing, expired or of another fleet. It
then joins over ``tls/`` endpoints only, presenting its certificate and trusting only the
fleet's CA (:func:`tls_cfg`). The router also requires a client certificate from that CA
(``enable_mtls``) and applies :func:`access_control`, default deny, where a subject is a
common name and the rules are, for fleet ``F`` and keys of :mod:`agent.wire.keys`:

=============== ============================================ ===============================
who             publishes                                    subscribes to
=============== ============================================ ===============================
robot-N.F       its state (``state/*/*/N``), ``cmd/N``,      every cell's states, the
                ``event/N``, ``metrics/N``; liveliness       mocap poses, the run info, its
                token ``alive/N``                            and the fleet's ``hold``;
                                                             liveliness ``alive/*``
backend.F       mocap poses, events (collisions, watchdog)   commands, states, ``hold/*``
recorder.F      nothing                                      everything of the fleet
operator.F      the run info, fleet-wide events (a run's     everything of the fleet
                start and end), ``hold/*`` (stop, resume)
viewer.F        fleet-wide events (that it is ready)         everything of the fleet
router.F        everything (another router of the fleet)     everything
=============== ============================================ ===============================

A robot subscribes to every robot's mocap pose, not only its own: a robot whose agent
died is an obstacle where motion capture sees it, and its neighbours follow its pose
(:class:`~agent.runtime.neighbours.Liveliness`). Reading a pose speaks for nobody.

``unjam run``'s embedded router applies the same grants without certificates, by the
user name of Zenoh's user-password authentication (:mod:`agent.runtime.credentials`,
:func:`authenticated_router_settings`): a subject is then a user, named as the common
name would be.

Zenoh applies a rule to a message whose key expression the rule's includes; a
subscription to a wider expression than a rule names (``unjam/F/**`` by a robot) is
denied as a whole. Everyone may query ``unjam/_round_trip``, which nothing answers but
the router (see ``ZenohTransport.close``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from agent.errors import ConfigError
from agent.wire import keys

from .certs import (
    ROLES,
    Identity,
    common_name,
    fleet_robots,
    load_identity,
    robot_of,
    robot_who,
)
from .credentials import RunCredentials, credentials_cfg, dictionary_cfg, read_credentials
from .zenoh_config import ZenohSettings, loopback_endpoint, settings_from_args

TLS = "transport/link/tls"
"""Zenoh's TLS settings."""
TLS_PROTOCOL = "tls"

_SUBSCRIBE = ["declare_subscriber"]
_PUBLISH = ["put", "delete"]


def add_secure_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--secure DIR`` to ``parser``."""
    parser.add_argument("--secure", metavar="DIR", default=None, type=Path,
                        help="join over mutual TLS with the certificates in DIR (unjam "
                        "certs init); every endpoint must then be tls/HOST:PORT")  # fmt: skip


def tls_cfg(identity: Identity, *, listen: bool = False) -> tuple[tuple[str, str], ...]:
    """Zenoh ``--cfg`` overrides that make ``identity`` join over mutual TLS (and, with
    ``listen``, accept TLS links that present a certificate of the fleet's CA)."""
    def path(p: Path) -> str:
        return json.dumps(str(p.resolve()))

    pairs = [(f"{TLS}/root_ca_certificate", path(identity.ca)),
             (f"{TLS}/enable_mtls", "true"),
             (f"{TLS}/connect_certificate", path(identity.certificate)),
             (f"{TLS}/connect_private_key", path(identity.key)),
             (f"{TLS}/close_link_on_expiration", "true")]  # fmt: skip
    if listen:
        pairs += [(f"{TLS}/listen_certificate", path(identity.certificate)),
                  (f"{TLS}/listen_private_key", path(identity.key))]  # fmt: skip
    return tuple(pairs)


def _only_tls(settings: ZenohSettings) -> None:
    for flag, endpoints in (("--connect", settings.connect), ("--listen", settings.listen)):
        for endpoint in endpoints:
            if endpoint.partition("/")[0] != TLS_PROTOCOL:
                raise ConfigError(field=flag, problem=f"{endpoint!r}: with --secure every "
                                  "endpoint is tls/HOST:PORT")  # fmt: skip


def secure_settings(settings: ZenohSettings, directory: str | Path, who: str,
                    fleet: str | None) -> ZenohSettings:  # fmt: skip
    """``settings`` over mutual TLS as ``who`` with the certificates in ``directory``
    (checked: :class:`ConfigError` if missing, expired or of another fleet than
    ``fleet``, which ``None`` takes from the certificate)."""
    identity = load_identity(directory, who, fleet)
    _only_tls(settings)
    listen = bool(settings.listen) or settings.mode == "router"
    return dataclasses.replace(settings, cfg=(*tls_cfg(identity, listen=listen),
                                              *settings.cfg))  # fmt: skip


def _rule(rule_id: str, flow: str, messages: Sequence[str],
          key_exprs: Sequence[str]) -> dict[str, Any]:  # fmt: skip
    return {"id": rule_id, "permission": "allow", "flows": [flow],
            "messages": list(messages), "key_exprs": list(key_exprs)}  # fmt: skip


def _grants(fleet: str, who: str) -> list[tuple[str, list[str], list[str]]]:
    """``(flow, messages, key expressions)`` that ``who`` is allowed: ``ingress`` what it
    sends the router, ``egress`` what the router sends it."""
    f = fleet
    everything = [keys.fleet_expr(f)]
    round_trip = [keys.ROUND_TRIP_EXPR]
    query = ("ingress", ["liveliness_query"], [keys.all_alive_expr(f), *round_trip])
    replies = ("egress", ["reply"], [keys.all_alive_expr(f), *round_trip])
    tokens = ("egress", ["liveliness_token"], [keys.all_alive_expr(f)])
    watch = ("ingress", ["declare_liveliness_subscriber"], [keys.all_alive_expr(f)])
    # A publisher sends only while the router has told it of a matching subscriber.
    interest = ("egress", ["declare_subscriber"], everything)
    if who == "router":
        anything = ["put", "delete", "declare_subscriber", "query", "reply",
                    "declare_queryable", "liveliness_token", "liveliness_query",
                    "declare_liveliness_subscriber"]  # fmt: skip
        scope = [f"{keys.PREFIX}/**"]
        return [("ingress", anything, scope), ("egress", anything, scope)]
    if who == "backend":
        heard = [keys.all_cmds_expr(f), keys.all_states_expr(f), keys.all_holds_expr(f)]
        return [("ingress", _PUBLISH, [keys.all_mocap_expr(f), keys.all_events_expr(f)]),
                ("ingress", _SUBSCRIBE, heard), ("egress", ["put"], heard),
                query, replies, tokens, watch, interest]  # fmt: skip
    if who in ("recorder", "viewer"):
        listen = [("ingress", _SUBSCRIBE, everything), ("egress", ["put"], everything),
                  query, replies]  # fmt: skip
        ready = ("ingress", _PUBLISH, [keys.event_key(f, None)])
        return listen if who == "recorder" else [*listen, ready, interest]
    if who == "operator":
        said = [keys.run_key(f), keys.event_key(f, None), keys.all_holds_expr(f)]
        return [("ingress", _PUBLISH, said), ("ingress", _SUBSCRIBE, everything),
                ("egress", ["put"], everything), query, replies, tokens, watch,
                interest]  # fmt: skip
    robot = _robot_id(who)
    said = [keys.robot_states_expr(f, robot), keys.cmd_key(f, robot),
            keys.event_key(f, robot), keys.metrics_key(f, robot)]  # fmt: skip
    heard = [keys.all_states_expr(f), keys.all_mocap_expr(f), keys.run_key(f),
             keys.hold_key(f, robot), keys.hold_key(f, None)]
    return [("ingress", _PUBLISH, said), ("ingress", _SUBSCRIBE, heard),
            ("egress", ["put"], heard),
            ("ingress", ["liveliness_token"], [keys.alive_key(f, robot)]),
            query, replies, tokens, watch, interest]  # fmt: skip


def _robot_id(who: str) -> int:
    robot = robot_of(who)
    if robot is None:
        raise ConfigError(field="--role", problem=f"{who!r} has no access rules")
    return robot


def access_control(fleet: str, robots: Sequence[int], *,
                   by: str = "cert_common_names") -> dict[str, Any]:  # fmt: skip
    """Zenoh's ``access_control`` section for ``fleet`` with ``robots``: default deny,
    each role and robot allowed what the module's table says, a subject told by its
    certificate's common name (``by`` ``"cert_common_names"``) or by its user name
    (``"usernames"``), which is spelled the same."""
    keys.check_fleet(fleet)
    if by not in ("cert_common_names", "usernames"):
        raise ConfigError(field="access_control", problem=f"no subjects by {by!r}")
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for who in [*ROLES, *map(robot_who, sorted(set(robots)))]:
        ids = []
        for n, (flow, messages, exprs) in enumerate(_grants(fleet, who)):
            rule_id = f"{who}-{n}"
            rules.append(_rule(rule_id, flow, messages, exprs))
            ids.append(rule_id)
        subjects.append({"id": who, by: [common_name(who, fleet)]})
        policies.append({"id": who, "rules": ids, "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}  # fmt: skip


def secure_router_settings(settings: ZenohSettings, directory: str | Path,
                           robots: Sequence[int] | None = None) -> ZenohSettings:  # fmt: skip
    """A router's ``settings`` in secure mode: TLS links only, client certificates of the
    fleet's CA required, :func:`access_control` for the robots with a certificate in
    ``directory`` (or ``robots``)."""
    secured = secure_settings(settings, directory, "router", None)
    identity = load_identity(directory, "router")
    if not settings.listen:
        raise ConfigError(field="--listen", problem="with --secure the router listens on "
                          "tls/HOST:PORT endpoints: give one")  # fmt: skip
    ids = fleet_robots(Path(directory)) if robots is None else list(robots)
    acl = json.dumps(access_control(identity.fleet, ids))
    return dataclasses.replace(secured, cfg=(*secured.cfg, ("access_control", acl)))


def open_secure_router(port: int, directory: str | Path) -> zenoh.Session:
    """A secure router inside this process on ``tls/127.0.0.1:<port>``; close the session
    to stop it."""
    plain = ZenohSettings(mode="router", listen=(loopback_endpoint(port, protocol=TLS_PROTOCOL),))
    return zenoh.open(secure_router_settings(plain, directory).to_config())


def authenticated_router_settings(settings: ZenohSettings, credentials: RunCredentials,
                                  robots: Sequence[int]) -> ZenohSettings:  # fmt: skip
    """A router's ``settings`` that admit only the users of ``credentials`` and apply
    :func:`access_control` to them by user name (``unjam run``'s embedded router)."""
    acl = json.dumps(access_control(credentials.fleet, robots, by="usernames"))
    return dataclasses.replace(settings, cfg=(*dictionary_cfg(credentials.dictionary),
                                              ("access_control", acl), *settings.cfg))


def open_authenticated_router(port: int, credentials: RunCredentials,
                              robots: Sequence[int]) -> zenoh.Session:  # fmt: skip
    """A router inside this process on ``tcp/127.0.0.1:<port>`` that admits only the
    users of ``credentials``; close the session to stop it."""
    plain = ZenohSettings(mode="router", listen=(loopback_endpoint(port),))
    return zenoh.open(authenticated_router_settings(plain, credentials, robots).to_config())


def with_credentials(settings: ZenohSettings, path: str | Path | None) -> ZenohSettings:
    """``settings`` authenticated with the credentials in ``path`` (``None``: as they are)."""
    if path is None:
        return settings
    return dataclasses.replace(settings, cfg=(*credentials_cfg(read_credentials(path)),
                                              *settings.cfg))


def router_config(settings: ZenohSettings, directory: str | Path,
                  robots: Sequence[int] | None = None) -> dict[str, Any]:  # fmt: skip
    """The configuration of a standalone ``zenohd`` that does what ``unjam router
    --secure`` does (``unjam certs router-config``)."""
    secured = secure_router_settings(settings, directory, robots)
    config: dict[str, Any] = {"mode": "router", "listen": {"endpoints": list(secured.listen)},
                              "scouting": {"multicast": {"enabled": secured.scout}}}
    if secured.connect:
        config["connect"] = {"endpoints": list(secured.connect)}
    for path, value in secured.cfg:
        node = config
        *parents, leaf = path.split("/")
        for name in parents:
            node = node.setdefault(name, {})
        try:
            node[leaf] = json.loads(value)
        except ValueError:
            raise ConfigError(field=f"--cfg {path}", problem=f"{value!r} is JSON5 that is "
                              "not JSON: write it in JSON here") from None  # fmt: skip
    return config


def settings_for(args: argparse.Namespace, who: str) -> ZenohSettings:
    """The Zenoh settings of a process's flags (:func:`add_secure_arg` and ``--credentials``
    too) as ``who``: plain, with the user and password of ``--credentials``, or in secure
    mode over mutual TLS with its checked certificate."""
    settings = with_credentials(settings_from_args(args), getattr(args, "credentials", None))
    directory = getattr(args, "secure", None)
    if directory is None:
        return settings
    return secure_settings(settings, directory, who, args.fleet)


__all__ = [
    "TLS",
    "access_control",
    "add_secure_arg",
    "authenticated_router_settings",
    "open_authenticated_router",
    "open_secure_router",
    "router_config",
    "secure_router_settings",
    "secure_settings",
    "settings_for",
    "tls_cfg",
    "with_credentials",
]
