"""Artifact names, kinds and refs.

A ref names one version of an artifact:

    name               the newest version of ``name``
    name:v3            version 3
    name:<alias>       the version an alias points to (``latest`` is the newest)
    name@sha256:<hex>  the version whose digest starts with ``<hex>`` (at least 8 hex digits)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from s2s.core.errors import RefError, RegistryError

# Patterns are used with fullmatch (a "$" would accept a trailing newline).
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
ALIAS_RE = re.compile(r"[A-Za-z][A-Za-z0-9._-]{0,63}")
KIND_RE = re.compile(r"[a-z][a-z0-9-]{0,31}")
VERSION_RE = re.compile(r"v([1-9][0-9]{0,17})")  # v1 … v999999999999999999 (fits SQLite's integers)
RESERVED_RE = re.compile(r"v[0-9]+")  # anything shaped like a version number is never an alias
HEX_RE = re.compile(r"[0-9a-f]{8,64}")
LATEST = "latest"

# The kinds stages publish. Extensions add theirs with :func:`register_kind`.
ARTIFACT_KINDS: set[str] = {"dataset", "dynamics", "policy", "evaluation", "report", "scenes", "export"}


def register_kind(kind: str) -> None:
    """Allow a new artifact kind (lower-case letters, digits and dashes)."""
    if not KIND_RE.fullmatch(kind):
        raise RegistryError(f"kind {kind!r}: use lower-case letters, digits and dashes")
    ARTIFACT_KINDS.add(kind)


def check_kind(kind: str) -> str:
    if kind not in ARTIFACT_KINDS:
        raise RegistryError(f"kind {kind!r} is unknown; known kinds: {', '.join(sorted(ARTIFACT_KINDS))}")
    return kind


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise RegistryError(
            f"artifact name {name!r} is invalid: use letters, digits, '.', '_' and '-', starting with a "
            "letter or digit, at most 128 characters"
        )
    return name


def check_alias(alias: str) -> str:
    if alias == LATEST or RESERVED_RE.fullmatch(alias) or not ALIAS_RE.fullmatch(alias):
        raise RegistryError(
            f"alias {alias!r} is invalid: start with a letter, use letters, digits, '.', '_' and '-'; "
            f"'{LATEST}' and version numbers like 'v3' are reserved"
        )
    return alias


@dataclass(frozen=True)
class Ref:
    """A parsed ref: exactly one of ``version``, ``alias`` or ``digest_prefix`` is set."""

    name: str
    version: int | None = None
    alias: str | None = None
    digest_prefix: str | None = None

    @classmethod
    def parse(cls, text: str) -> Ref:
        if not isinstance(text, str) or not text.strip():
            raise RefError(f"ref {text!r}: empty")
        text = text.strip()
        if "@" in text:
            name, _, rest = text.partition("@")
            algo, _, hexpart = rest.partition(":")
            if algo != "sha256" or not HEX_RE.fullmatch(hexpart):
                raise RefError(f"ref {text!r}: expected name@sha256:<at least 8 lower-case hex digits>")
            return cls(_name(name, text), digest_prefix=hexpart)
        name, sep, tag = text.partition(":")
        if not sep:
            return cls(_name(name, text), alias=LATEST)
        match = VERSION_RE.fullmatch(tag)
        if match:
            return cls(_name(name, text), version=int(match.group(1)))
        if tag == LATEST or (ALIAS_RE.fullmatch(tag) and not RESERVED_RE.fullmatch(tag)):
            return cls(_name(name, text), alias=tag)
        raise RefError(f"ref {text!r}: the part after ':' must be a version like v3 or an alias")

    def __str__(self) -> str:
        if self.version is not None:
            return f"{self.name}:v{self.version}"
        if self.digest_prefix is not None:
            return f"{self.name}@sha256:{self.digest_prefix}"
        return self.name if self.alias == LATEST else f"{self.name}:{self.alias}"


def digest_ref(name: str, digest: str) -> str:
    """The immutable ref of a version, as recorded for parents: ``name@sha256:<full digest>``."""
    return f"{name}@sha256:{digest}"


def _name(name: str, text: str) -> str:
    if not NAME_RE.fullmatch(name):
        raise RefError(f"ref {text!r}: {name!r} is not a valid artifact name")
    return name
