"""Job states and the transitions between them: the one list the store enforces.

A job is `succeeded` only once its manifest on disk lists every shard, and a state change is
a committed SQLite transaction, so a crash at any moment leaves either the old state or the
new one, never a job that claims more than its directory holds.
"""

from __future__ import annotations

from enum import StrEnum


class JobState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in TERMINAL


TERMINAL = frozenset({JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED})

# from -> the states it may move to
TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    JobState.QUEUED: frozenset({JobState.RUNNING, JobState.CANCELLED}),
    # back to queued: the server stopped (or died) while it ran, and it resumes on restart
    JobState.RUNNING: frozenset(
        {JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED, JobState.QUEUED}
    ),
    JobState.SUCCEEDED: frozenset(),
    # retried: it resumes from its manifest, the shards it finished kept
    JobState.FAILED: frozenset({JobState.QUEUED}),
    JobState.CANCELLED: frozenset(),
}


def sources(target: JobState) -> list[JobState]:
    """The states a job may be in to move to `target`."""
    return [s for s, to in TRANSITIONS.items() if target in to]
