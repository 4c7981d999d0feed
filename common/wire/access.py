"""Who may join a cluster's Zenoh router and who may publish what: identities, their files, the ACL.

Off loopback the router admits only sessions that show a certificate signed
by the cluster's CA (mutual TLS); the certificate's common name is the
session's identity. Where TLS cannot be had, a user name (the identity) and
its password do instead, checked against the router's ``passwords.txt``
(Zenoh's challenge and response: the password never crosses the wire, but
the traffic is not encrypted). ``labyrinth certs`` makes both, one identity
each, into one folder, named as :class:`CertFiles` says.

The router's access control (Zenoh's ``access_control`` section, built by
:func:`roles_acl`) then decides per message, on what a session sends in:

- the learner alone publishes (or answers queries on) ``labyrinth/*/weights/**``;
- the labeller service alone publishes ``labyrinth/*/labels/*``;
- the actor alone publishes ``labyrinth/*/states/*``;
- everything else is allowed to every identity (metrics, control, eval,
  liveliness, the rig's ROS 2 keys), and what the router sends out is not
  filtered.

It denies by rule and allows by default: every session matches the subject
``anyone``, which denies the three data keys, and an owner's own subject
denies the other two only. Zenoh allows a message when any of a session's
subjects allows it, and within one subject a deny wins. A router that
relays for another router (identity ``router``) may relay everything.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from common.wire.keys import Keys

IDENTITIES = {
    "router": "the Zenoh router (`labyrinth router`); its certificate names the hosts it listens on",
    "learner": "the learner: the only one that publishes weights",
    "labeler": "the labeller service (`labyrinth labeler`, `labyrinth label`): the only one that publishes labels",
    "actor": "the rig actor: the only one that publishes states",
    "evaluator": "the held-out evaluator (`labyrinth actor --evaluate`)",
    "dagger": "the launcher's own session (`labyrinth dagger`): metrics, evaluations, control",
    "monitor": "`labyrinth monitor`, `record` and `replay`",
    "rig": "the fake CyberRunner (`labyrinth fake-rig`)",
}
"""Every identity a certificate is made for: name -> who shows it."""

CA_FILE = "ca.pem"
PASSWORDS_FILE = "passwords.txt"
"""The router's user/password dictionary: one ``identity:password`` line per identity."""


@dataclass(frozen=True)
class CertFiles:
    """The files one identity needs, in a folder made by ``labyrinth certs``."""

    folder: Path
    identity: str

    @property
    def ca(self) -> Path:
        """The cluster's CA certificate (every identity's certificates are checked against it)."""
        return self.folder / CA_FILE

    @property
    def cert(self) -> Path:
        return self.folder / f"{self.identity}.pem"

    @property
    def key(self) -> Path:
        """The identity's private key: it proves the certificate is yours; copy it only where that role runs."""
        return self.folder / f"{self.identity}.key"

    @property
    def password(self) -> Path:
        """The identity's password, where user/password stands in for TLS; as secret as the key."""
        return self.folder / f"{self.identity}.password"

    @property
    def passwords(self) -> Path:
        """Every identity's password, for the router only."""
        return self.folder / PASSWORDS_FILE


def _every_run(key: str) -> str:
    """A key of one run made a key expression of every run: ``labyrinth/<run>/rest`` -> ``labyrinth/*/rest``."""
    root, _run, rest = key.split("/", 2)
    return f"{root}/*/{rest}"


_ANY_RUN = Keys("run")
DATA_KEYS = {
    "weights": ("learner", _every_run(_ANY_RUN.weights) + "/**"),  # the weights and the learner's queryable
    "labels": ("labeler", _every_run(_ANY_RUN.all_labels)),
    "states": ("actor", _every_run(_ANY_RUN.all_states)),
}
"""Traffic that only one identity may publish: name -> (owner, key expression of every run)."""

PUBLISH = ("put", "delete", "declare_queryable", "reply")
"""The messages that count as publishing on a key (answering a query publishes too)."""


def roles_acl() -> dict:
    """Zenoh's ``access_control`` section for a router: only each data key's owner publishes on it."""
    rules = [{"id": f"no-{name}", "messages": list(PUBLISH), "flows": ["ingress"], "permission": "deny",
              "key_exprs": [key]} for name, (_owner, key) in DATA_KEYS.items()]
    rules.append({"id": "relay", "messages": list(PUBLISH), "flows": ["ingress"], "permission": "allow",
                  "key_exprs": ["**"]})
    owners = [owner for owner, _key in DATA_KEYS.values()]
    subjects = [{"id": "anyone"}]
    for name in (*owners, "router"):  # an identity shown by its certificate, or by its user name and password
        subjects += [{"id": name, "cert_common_names": [name]}, {"id": f"{name}-user", "usernames": [name]}]
    policies = [{"id": "anyone", "rules": [f"no-{name}" for name in DATA_KEYS], "subjects": ["anyone"]}]
    for name, (owner, _key) in DATA_KEYS.items():
        policies.append({"id": owner, "rules": [f"no-{other}" for other in DATA_KEYS if other != name],
                         "subjects": [owner, f"{owner}-user"]})
    policies.append({"id": "router", "rules": ["relay"], "subjects": ["router", "router-user"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}
