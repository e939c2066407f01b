"""The Zenoh access-control list of a secured deployment (``ncs secure-config``), as plain data.

Each role is one ACL *subject*: a client whose TLS certificate has the role as its common
name **and** who logged in (usrpwd) with the role as its user name. The router's default is
``deny``; a role may, on the messages it brings in (``ingress``):

- put only on the keys it writes (:func:`put_keys`, the same writers as
  :func:`network.keys.writer_of`: data plane, lockstep control keys, its own status, and for
  the orchestrator the run's command key);
- declare liveliness tokens only under its own names (``alive/<role>``, ``alive/<role>-files``,
  ``instance/<role>/*``) and serve (queryable, reply) only its own files (``ctl/files/<role>/*``);
- subscribe and ask (subscribers, queries, liveliness subscribers and queries) anywhere in the
  run's key space ``ncs/<run>/**``.

What the router sends out to an authenticated role (``egress``) is allowed within
``ncs/<run>/**``: it was checked on its way in. Everything else, deletes and every key outside
the testbed's included, is denied. The run is one id (processes started by hand with
``--run-id``) or ``*``, every run (``ncs run`` adds a random suffix to its key prefix).
"""

from __future__ import annotations

from typing import Any

from ncs.network.keys import PREFIX, ROLES, check_chunk, robot_keys_written_by

#: Every message type of the Zenoh 1.x ACL.
MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
            "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
#: What any role may bring in anywhere in the run's key space: reading, never writing.
OBSERVE = ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query")
#: The key chunk that matches any robot (r0, r1, ...): Zenoh's sub-chunk wildcard.
ANY_ROBOT = "r$*"
FILES_SUFFIX = "-files"


def run_root(run: str = "*") -> str:
    """``ncs/<run>``: one run, or every run with ``*``."""
    return f"{PREFIX}/{run if run == '*' else check_chunk('--run', run)}"


def process_names(role: str) -> tuple[str, ...]:
    """The names a process of ``role`` may go by: the role, and for plant and controller also a
    fleet's worker names (``plant-w0``, …: :func:`network.keys.worker_name`), as a key chunk."""
    check_chunk("role", role)
    return (role, f"{role}-w$*") if role in ("plant", "controller") else (role,)


def put_keys(role: str, run: str = "*") -> tuple[str, ...]:
    """The key expressions ``role`` puts on in run ``run`` (every robot's)."""
    root = run_root(run)
    robot = tuple(f"{root}/{plane}/{ANY_ROBOT}/{suffix}" for plane, suffix in robot_keys_written_by(role))
    command = (f"{root}/ctl/command",) if role == "orchestrator" else ()
    return (*robot, *command, *(f"{root}/ctl/status/{name}" for name in process_names(role)))


def liveliness_keys(role: str, run: str = "*") -> tuple[str, ...]:
    root = run_root(run)
    return tuple(key for name in process_names(role) for key in
                 (f"{root}/alive/{name}", f"{root}/alive/{name}{FILES_SUFFIX}", f"{root}/instance/{name}/*"))


def file_keys(role: str, run: str = "*") -> tuple[str, ...]:
    return tuple(f"{run_root(run)}/ctl/files/{name}/*" for name in process_names(role))


def _rule(rule_id: str, messages: tuple[str, ...], flow: str, keys: tuple[str, ...]) -> dict[str, Any]:
    return {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow",
            "key_exprs": list(keys)}


def access_control(run: str = "*", roles: tuple[str, ...] = ROLES) -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, each role its own keys (see the module)."""
    space = (f"{run_root(run)}/**",)
    rules = [_rule("observe", OBSERVE, "ingress", space), _rule("deliver", MESSAGES, "egress", space)]
    subjects, policies = [], []
    for role in roles:
        own = [_rule(f"{role}-put", ("put",), "ingress", put_keys(role, run)),
               _rule(f"{role}-liveliness", ("liveliness_token",), "ingress", liveliness_keys(role, run)),
               _rule(f"{role}-files", ("declare_queryable", "reply"), "ingress", file_keys(role, run))]
        rules += own
        subjects.append({"id": role, "cert_common_names": [role], "usernames": [role]})
        policies.append({"id": role, "rules": ["observe", "deliver", *(r["id"] for r in own)], "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
