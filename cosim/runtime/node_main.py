"""The body of ``cosim node plant|controller|worker``, and the entry of a launched node process.

A launched run starts 16 node processes on 2 cores. Parsing their command lines with typer costs about
0.15 s of CPU per process (typer, and a pydantic type adapter per option), i.e. over 1 s of the run's
start-up, for command lines that only the launcher writes. So ``python -m cosim node ... --parent-pid P``
(the launcher's form, :func:`cosim.runtime.execution.node_args`) is read by :func:`parse_launched`, a
strict parser of the same flags (:data:`SHARED_FLAGS`, from which the typer command ``cosim node`` is
built too, with its help texts). Anything else -- a node started by hand, ``--help``, a flag it does not
know -- goes to the typer CLI, with its usage messages.

Both paths end in :func:`run_node`: one body, one exit status.
"""

from __future__ import annotations

import os
import sys
import types
from dataclasses import dataclass
from typing import Any, Union, get_args, get_origin

from cosim.errors import CosimError
from cosim.runtime.parentwatch import die_with_parent

DEFAULT_NODE_STARTUP_S = 600.0
#: the launcher's Zenoh user/password dictionary (runs whose authentication is derived from the secret)
AUTH_DICTIONARY_ENV = "COSIM_ZENOH_DICTIONARY"
NODE_ROLES = ("plant", "controller", "worker")


@dataclass
class NodeArgs:
    """The options every ``cosim node plant|controller|worker`` command shares (:data:`SHARED_FLAGS`)."""

    run_id: str
    connect: list[str]
    listen: list[str] | None
    user: str | None
    password_env: str | None
    tls_root_ca: str | None
    tls_certificate: str | None
    tls_private_key: str | None
    lease_ms: int | None
    peer: bool
    base_dir: str | None
    parent_pid: int | None
    nice: int
    secret_file: str | None
    secret_env: str | None
    config_timeout: float | None
    startup_timeout: float | None
    auth_from_secret: bool = False


@dataclass(frozen=True)
class Flag:
    """One command-line option: the field it fills, its flag, its type (as typer reads the annotation),
    its default (``...``: required) and whether ``--help`` hides it."""

    field: str
    flag: str
    annotation: Any
    default: Any = None
    hidden: bool = False


#: the shared options, in NodeArgs order (the typer commands list them in this order too)
SHARED_FLAGS: tuple[Flag, ...] = (
    Flag("run_id", "--run-id", str, ...),
    Flag("connect", "--connect", list[str], ...),
    Flag("listen", "--listen", list[str] | None),
    Flag("user", "--user", str | None),
    Flag("password_env", "--password-env", str | None),
    Flag("tls_root_ca", "--tls-root-ca", str | None),
    Flag("tls_certificate", "--tls-certificate", str | None),
    Flag("tls_private_key", "--tls-private-key", str | None),
    Flag("lease_ms", "--lease-ms", int | None),
    Flag("peer", "--peer", bool, False),
    Flag("base_dir", "--base-dir", str | None),
    Flag("parent_pid", "--parent-pid", int | None, hidden=True),
    Flag("nice", "--nice", int, 0, hidden=True),
    Flag("secret_file", "--secret-file", str | None),
    Flag("secret_env", "--secret-env", str | None),
    Flag("config_timeout", "--config-timeout", float | None, hidden=True),  # old name of --startup-timeout
    Flag("startup_timeout", "--startup-timeout", float | None),
    Flag("auth_from_secret", "--auth-from-secret", bool, False),
)

#: each role's own options
OWN_FLAGS: dict[str, tuple[Flag, ...]] = {
    "plant": (Flag("agent", "--agent", str, ...),),
    "controller": (Flag("agent", "--agent", str, ...),),
    "worker": (Flag("name", "--name", str, ...), Flag("plants", "--plants", str, ""),
               Flag("controllers", "--controllers", str, "")),
}


def _base_type(annotation: Any) -> tuple[Any, bool]:
    """``(scalar type, repeatable)`` of an annotation such as ``List[str] | None``."""
    if get_origin(annotation) in (Union, types.UnionType):
        annotation = next(a for a in get_args(annotation) if a is not type(None))
    if get_origin(annotation) is list:
        return get_args(annotation)[0], True
    return annotation, False


def parse_launched(argv: list[str]) -> tuple[str, dict[str, Any], NodeArgs] | None:
    """``(role, own options, shared options)`` of a launcher-written node command line (the arguments after
    ``cosim``), or ``None`` when it is not one -- not launched (no ``--parent-pid``), or anything this strict
    parser does not know: the typer CLI then reads it and reports what is wrong."""
    if len(argv) < 2 or argv[0] != "node" or argv[1] not in NODE_ROLES or "--parent-pid" not in argv:
        return None
    role = argv[1]
    table = {f.flag: f for f in SHARED_FLAGS + OWN_FLAGS[role]}
    values: dict[str, Any] = {}
    rest = argv[2:]
    i = 0
    while i < len(rest):
        f = table.get(rest[i])
        if f is None:
            return None
        kind, repeat = _base_type(f.annotation)
        if kind is bool:
            values[f.field] = True
            i += 1
            continue
        if i + 1 >= len(rest):
            return None
        try:
            val = kind(rest[i + 1])
        except ValueError:
            return None
        if repeat:
            values.setdefault(f.field, []).append(val)
        elif f.field in values:
            return None
        else:
            values[f.field] = val
        i += 2
    for f in table.values():
        if f.field not in values:
            if f.default is ...:
                return None
            values[f.field] = f.default
    own = {f.field: values.pop(f.field) for f in OWN_FLAGS[role]}
    return role, own, NodeArgs(**values)


class NodeUsageError(CosimError, ValueError):
    """A node command that cannot start as given (exit status 2)."""


def _secret(secret_file: str | None, secret_env: str | None) -> bytes | None:
    """The run secret of a node (issue 9), or :class:`NodeUsageError` naming what is missing."""
    from cosim.runtime.integrity import SECRET_ENV, IntegrityError, enabled, read_secret_file, secret_from_env

    if not enabled():  # COSIM_INTEGRITY=off: measurements only
        return None
    try:
        if secret_file:
            return read_secret_file(secret_file)
        secret = secret_from_env(secret_env or SECRET_ENV)
    except IntegrityError as exc:
        raise NodeUsageError(str(exc)) from None
    if secret is None:
        raise NodeUsageError(f"no run secret: give --secret-file FILE (the file the scheduler wrote) or --secret-env "
                             f"VAR (environment variable {secret_env or SECRET_ENV} is not set)")
    return secret


def network_options(a: NodeArgs, secret: bytes | None = None, auth_dir: str | None = None):
    """The Zenoh options of a node (:class:`~cosim.runtime.transport.NetworkOptions`). With
    ``--auth-from-secret`` the Zenoh user/password are derived from the run secret; a node that listens
    (a mesh peer) also accepts only them (a dictionary file in ``auth_dir``)."""
    from dataclasses import replace

    from cosim.runtime.transport import network_options_from, write_auth_dictionary

    if a.auth_from_secret:
        from cosim.runtime.integrity import zenoh_credentials

        if secret is None:
            raise NodeUsageError("--auth-from-secret needs the run secret (--secret-file or --secret-env)")
        user, derived = zenoh_credentials(secret)
        opts = network_options(replace(a, auth_from_secret=False, user=None, password_env=None))
        dic: str | None = None
        if auth_dir and a.listen:
            dic = os.path.join(auth_dir, "users.txt")
            if not os.path.isfile(dic):
                write_auth_dictionary(dic, user, derived)
        return replace(opts, user=user, password=derived, auth_dictionary=dic)
    password: str | None = None
    if a.password_env:
        password = os.environ.get(a.password_env)
        if password is None:
            raise NodeUsageError(f"--password-env {a.password_env}: the variable is not set")
    return network_options_from(mode="peer" if a.peer else "client", connect=a.connect, listen=a.listen, user=a.user,
                                password=password, tls_root_ca=a.tls_root_ca, tls_certificate=a.tls_certificate,
                                tls_private_key=a.tls_private_key, lease_ms=a.lease_ms,
                                connect_timeout_s=(a.startup_timeout or a.config_timeout) or DEFAULT_NODE_STARTUP_S)


def hosted(role: str, own: dict[str, Any]) -> tuple[str, list[str], list[str]]:
    """``(process name, plants, controllers)`` of a node command."""
    if role == "worker":
        split = lambda text: [a for a in text.split(",") if a]  # noqa: E731
        return f"worker {own['name']}", split(own["plants"]), split(own["controllers"])
    agent = own["agent"]
    return f"{role} {agent}", ([agent] if role == "plant" else []), ([agent] if role == "controller" else [])


def run_node(name: str, a: NodeArgs, plants: list[str], controllers: list[str]) -> int:
    """Run one node process to its end; its exit status (2: the command cannot start as given)."""
    import tempfile

    # a listening node (mesh peer) needs a user/password dictionary file: the launcher's (in the run's
    # temporary folder, which the scheduler removes), else a private one of this process
    shared = os.environ.get(AUTH_DICTIONARY_ENV)
    auth_dir = None
    if a.auth_from_secret and a.listen and not (shared and os.path.isfile(shared)):
        auth_dir = tempfile.TemporaryDirectory(prefix="cosim-node-auth-")
    try:
        where = auth_dir.name if auth_dir else (os.path.dirname(shared) if shared else None)
        return _run_node(name, a, plants, controllers, where)
    finally:
        if auth_dir is not None:
            auth_dir.cleanup()


def _run_node(name: str, a: NodeArgs, plants: list[str], controllers: list[str], auth_dir: str | None) -> int:
    from cosim.runtime.host import run_host
    from cosim.runtime.stackdump import arm
    from cosim.runtime.transport import TransportError

    try:
        secret = _secret(a.secret_file, a.secret_env)
        opts = network_options(a, secret, auth_dir)
    except NodeUsageError as exc:
        sys.stderr.write(f"cosim node: error: {exc}\n")
        return 2
    config_timeout = a.startup_timeout or a.config_timeout
    die_with_parent(a.parent_pid)
    arm()  # SIGUSR1: every thread's stack to stderr, which the scheduler asks for when it suspects us
    if a.nice:
        os.nice(a.nice)
    try:
        return run_host(name, a.run_id, opts, plants, controllers, base_dir=a.base_dir,
                        config_timeout_s=config_timeout or DEFAULT_NODE_STARTUP_S, launched=a.parent_pid is not None,
                        secret=secret)
    except TransportError as exc:
        sys.stderr.write(f"cosim node: error: {exc}\n")
        return 1


def main_launched(argv: list[str]) -> int | None:
    """The exit status of a launched node process, or ``None`` if ``argv`` is for the typer CLI."""
    parsed = parse_launched(argv)
    if parsed is None:
        return None
    role, own, args = parsed
    name, plants, controllers = hosted(role, own)
    return run_node(name, args, plants, controllers)


__all__ = ["DEFAULT_NODE_STARTUP_S", "Flag", "NodeArgs", "NodeUsageError", "OWN_FLAGS", "SHARED_FLAGS",
           "hosted", "main_launched", "network_options", "parse_launched", "run_node"]
