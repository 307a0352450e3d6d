"""Who is who on the lab network, as data: the identities of a lab PKI and their roles.

`wire/pki.py` makes and checks the certificates (X.509, which costs about 0.1 s of CPU to
import); everything that only names an identity or a role (the command-line options, the
access control, a session's TLS settings) imports this module instead, so a command that
is not asked for `--secure` never loads cryptography.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

CA_NAME = "ca"
"""The CA's files in a lab PKI directory: ca.pem (everyone's trust root) and ca.key."""
BASE_IDENTITY = "base"
OPERATOR_IDENTITY = "operator"
"""The identity the command-line tools (event, estop, resume, status) use by default."""


class Role(enum.Enum):
    """What an identity may do on the lab network (eventstl.wire.acl turns it into rules)."""

    BASE = "base"
    ROBOT = "robot"
    OPERATOR = "operator"
    OBSERVER = "observer"
    MOCAP = "mocap"


@dataclass(frozen=True)
class Identity:
    """One certificate of a lab PKI directory."""

    name: str
    role: Role
    certificate: Path
    key: Path
