"""One base error for the project; every user-facing error subclasses it and a built-in."""


class MavformError(Exception):
    """Base of every error mavform raises on purpose."""


class ScenarioError(MavformError, ValueError):
    """A scenario file is malformed; the message names the field."""


class TopologyError(ScenarioError):
    """The graph violates Assumption 1 (a follower cannot be reached from the leader)."""


class FunnelError(ScenarioError):
    """Offsets and funnels violate the pre-flight separation check (10) / ERRATA 14."""


class SynthesisInfeasible(MavformError, RuntimeError):
    """An LMI synthesis did not return an optimal solution."""

    def __init__(self, status: str, detail: str = ""):
        self.status = status
        super().__init__(f"synthesis infeasible (solver status: {status}){': ' + detail if detail else ''}")
