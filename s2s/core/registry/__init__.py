"""The embedded artifact registry: SQLite index + content-addressed files + one manifest per version.

See ``docs/registry.md`` for the on-disk format and the guarantees.
"""

from s2s.core.registry.maintenance import GcPlan, ReindexReport, gc, reindex, verify
from s2s.core.registry.manifest import FileEntry, Version
from s2s.core.registry.refs import ARTIFACT_KINDS, Ref, register_kind
from s2s.core.registry.store import Registry, Staging

__all__ = [
    "ARTIFACT_KINDS", "FileEntry", "GcPlan", "Ref", "Registry", "ReindexReport", "Staging", "Version", "gc",
    "register_kind", "reindex", "verify",
]
