"""What the subcommands share: the parser class (one-line errors), the help formatter (defaults as typed), the
option types, the scenario / gains / run-folder / GCS option sets, and THE loader of a run's inputs.

Every subcommand reads its scenario through :func:`load_inputs`, so every run validates the same things and
states the same :func:`departures` from the built-in scenario in its metrics.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass
from typing import Callable

from mavform.core.gains import GainSet, sampled_radius
from mavform.errors import MavformError, ScenarioError
from mavform.gains_default import default_gains
from mavform.link import ports
from mavform.scenario import Control, Scenario, load_scenario, with_followers_checked

#: ``--gains`` values that name a design; anything else is a gains.json path.
GAINS_DESIGNS = ("synthesized", "hand")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr, ``PROG: error: MESSAGE``, and exit code 2.

    Subparsers made by :meth:`add_subparsers` are of the same class, so every subcommand behaves alike; an
    unknown option after a subcommand is reported by that subcommand's parser (argparse leaves it to the top).
    """

    _commands = None                       # the subparsers action, once added
    #: help texts that come from the scenario in use: "description" or an option's dest -> text(scenario)
    scenario_texts: dict[str, Callable[[Scenario], str]] | None = None
    _scenario_arg: str | None = None       # --scenario as given on this parser's command line

    def parse_known_args(self, args=None, namespace=None):
        if self.scenario_texts:            # before argparse: --help may come before --scenario
            self._scenario_arg = _scenario_arg(sys.argv[1:] if args is None else list(args))
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        if self.scenario_texts:
            self._fill_scenario_texts()
        return super().format_help()

    def _fill_scenario_texts(self) -> None:
        """The help texts of :attr:`scenario_texts` for the scenario of ``--scenario`` (else the built-in one;
        a file that does not load is named with its error, and the built-in scenario is described)."""
        note = ""
        try:
            scn = load_scenario(self._scenario_arg)
        except MavformError as exc:
            scn, note = load_scenario(None), f" [--scenario {self._scenario_arg}: {exc}; the built-in scenario shown]"
        for key, text in self.scenario_texts.items():
            if key == "description":
                self.description = text(scn) + note
            for action in self._actions:
                if action.dest == key:
                    action.help = text(scn).replace("%", "%%")

    def add_subparsers(self, **kwargs):
        self._commands = super().add_subparsers(**kwargs)
        return self._commands

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            parser = self
            if self._commands is not None:
                parser = self._commands.choices.get(getattr(ns, self._commands.dest, None), self)
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return ns

    def error(self, message: str):
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: VALUE)`` to an option's help when the default is a value the user could type.

    Not for a default of None or False (the help text says in words what happens then), nor when the help
    already states its default. A default is given as the user types it (``"127.0.0.1:14550"``, converted by
    the option's type), so the help shows it that way.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (not action.option_strings or "(default" in text or default is None or default is False
                or default is argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


def add_command(sub, name: str, *, help: str, description: str | Callable[[Scenario], str]
                ) -> argparse.ArgumentParser:
    """A subcommand parser with the project's formatter (the parser class is inherited from the parent).

    ``description`` may be a function of the scenario in use (``--scenario``, else the built-in one), called
    when the help is shown."""
    if not callable(description):
        return sub.add_parser(name, help=help, description=description, formatter_class=HelpFormatter)
    p = sub.add_parser(name, help=help, formatter_class=HelpFormatter)
    p.scenario_texts = {"description": description}
    return p


def _scenario_arg(args: list[str]) -> str | None:
    """The value of ``--scenario`` in ``args`` (``--scenario F``, ``--scenario=F`` or a prefix such as
    ``--scen F``), None if it is not there."""
    for k, arg in enumerate(args):
        name, eq, value = arg.partition("=")
        if len(name) > 4 and "--scenario".startswith(name):
            if eq:
                return value
            return args[k + 1] if k + 1 < len(args) else None
    return None


# ---------------------------------------------------------------------------------------------------- types
def _argument_type(parse, name: str):
    """An argparse ``type`` from a parser that raises ValueError: its message becomes argparse's error."""
    def convert(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = name
    return convert


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"expected a finite number > 0, got {text!r}")
    return v


def _non_negative_int(text: str) -> int:
    s = text.strip()
    if not s.isdigit():
        raise ValueError(f"expected a non-negative integer, got {text!r}")
    return int(s)


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        s = text.strip()
        if not s.isdigit() or not lo <= int(s) <= hi:
            raise ValueError(f"expected an integer {lo}..{hi}, got {text!r}")
        return int(s)
    return parse


def _lag_ms(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"expected milliseconds 0..1000, got {text!r}") from None
    if not (math.isfinite(v) and 0 <= v <= 1000):
        raise ValueError(f"expected milliseconds 0..1000, got {text!r}")
    return v


positive_float = _argument_type(_positive_float, "positive_float")
lag_ms = _argument_type(_lag_ms, "lag_ms")

#: the fault estimator's lag behind the control over a real-time link (covers 0-50 ms of jitter each way at 50 Hz)
REAL_TIME_LAG_MS = 80.0
LAG_HELP = ("telemetry ms the fault detector and the fault observer run behind the control, so that late samples "
            "and late setpoints are used as what they are instead of looking like faults (docs/supervisor.md, "
            "'Link jitter'); detections are announced that much later; 0: at the present")
non_negative_int = _argument_type(_non_negative_int, "non_negative_int")
follower_count = _argument_type(_int_in(1, 253), "follower_count")      # sysids 2..254 (255: the GCS's)
sysid = _argument_type(_int_in(1, 255), "sysid")
port = _argument_type(lambda text: ports.parse_port(text, allow_zero=False), "port")
host_port = _argument_type(ports.parse_host_port, "host_port")


# ---------------------------------------------------------------------------------------------- option sets
def add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML file (default: the built-in paper Section 5 scenario)")
    p.add_argument("--seed", type=non_negative_int, default=None, metavar="N",
                   help="override the scenario's seed (initial errors, wind phases and noise)")
    p.add_argument("--followers", type=follower_count, default=None, metavar="N",
                   help="number of followers (default: the scenario's); extra followers extend the graph as "
                        "mavform-sitl --followers does (give both the same N)")


#: what --help says about the gains cache (``mavform.gaincache``)
CACHE_HELP = ("synthesized gains are cached on disk, keyed by a hash of the scenario's synthesis inputs, the "
              "synthesis options and the code version, in $MAVFORM_CACHE_DIR, else $XDG_CACHE_HOME/mavform, else "
              "~/.cache/mavform (`mavform cache path`); `mavform cache clear` empties it")


def add_gains_option(p: argparse.ArgumentParser) -> None:
    """``--gains`` and ``--no-cache``."""
    p.add_argument("--gains", default=None, metavar="SOURCE",
                   help="'synthesized' (LMI synthesis), 'hand' (documented pole placement) or a gains.json path "
                        "(default: the scenario's control.gains, 'synthesized'); " + CACHE_HELP)
    p.add_argument("--no-cache", action="store_true",
                   help="solve the synthesis again instead of reading the gains cache (which is left as it is)")


def add_run_folder_options(p: argparse.ArgumentParser, *, contents: str,
                           duration_help: str | Callable[[Scenario], str], never_overwrite: bool = False) -> None:
    """``--out``, ``--duration`` (its help may be a function of the scenario in use, as in :func:`add_command`)
    and ``--no-figures``. ``never_overwrite``: the command keeps a non-empty ``--out``
    (:func:`mavform.cli.runfolder.claim_run_dir`), and its help says so."""
    keep = ("; if DIR exists and is not empty it is never overwritten: the run goes to DIR-2 (DIR-3, ...), "
            "named on stderr" if never_overwrite else "")
    p.add_argument("--out", metavar="DIR", default=None,
                   help=f"run folder for {contents} (default: a new folder under runs/){keep}")
    if callable(duration_help):
        p.scenario_texts = {**(p.scenario_texts or {}), "duration": duration_help}
        p.add_argument("--duration", type=positive_float, default=None, metavar="S")
    else:
        p.add_argument("--duration", type=positive_float, default=None, metavar="S", help=duration_help)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def add_gcs_option(p: argparse.ArgumentParser, *, help: str) -> None:
    p.add_argument("--gcs", type=host_port, default=ports.format_host_port(ports.DEFAULT_GCS), metavar="HOST:PORT",
                   help=help)


#: the supervisor's outputs (mavform.adapters.OUTPUTS) and the SITL's airframes (sitl.airframes)
OUTPUT_CHOICES = ("accel", "px4-attitude", "ardupilot-attitude", "ardupilot-slew")


def add_output_options(p: argparse.ArgumentParser, *, airframe: bool = False) -> None:
    """``--output`` (and ``--airframe`` for a command that starts the fleet too)."""
    p.add_argument("--output", choices=OUTPUT_CHOICES, default=None,
                   help="what the supervisor sends the followers (docs/autopilots.md; default: the scenario's "
                        "control.output, accel; px4-attitude when --airframe is realistic or jsbsim): accel = "
                        "mavform's acceleration setpoint "
                        "(SET_POSITION_TARGET_LOCAL_NED 3135, mavform's SITL only); px4-attitude = "
                        "SET_ATTITUDE_TARGET mask 7 (PX4 OFFBOARD); ardupilot-attitude = SET_ATTITUDE_TARGET "
                        "mask 132 + DO_REPOSITION (ArduPlane GUIDED); ardupilot-slew = GUIDED_CHANGE_HEADING / "
                        "SPEED / ALTITUDE")
    if airframe:
        p.add_argument("--airframe", metavar="ideal|realistic|jsbsim:MODEL", default=None,
                       help="what the fleet flies (default: the scenario's control.airframe; realistic when "
                            "that is ideal and the output is an attitude one): ideal = the paper's point mass; "
                            "realistic = attitude loops, thrust, drag polar, stall; jsbsim:MODEL = JSBSim")


def resolve_output(scn: Scenario, output: str | None, airframe: str | None = None) -> tuple[str, str, str]:
    """(output, airframe, autopilot profile) of a run: the options over the scenario's ``control``; an attitude
    output on the ideal airframe (which flies accelerations only) takes the realistic one, an airframe with
    attitude loops given without an output takes ``px4-attitude``; ``ardupilot-*`` outputs fly ArduPlanes."""
    chosen = output is not None
    output = output or scn.control.output
    if airframe is None:
        airframe = scn.control.airframe
        if output != "accel" and airframe == "ideal":
            airframe = "realistic"
    elif not chosen and output == "accel" and airframe != "ideal":
        # an airframe with attitude loops flies acceleration setpoints through them (lagged): the paper's law
        # diverges there (demo --airframe realistic: 4.8 m of separation); PX4's attitude output flies it as
        # designed. ``--output accel`` still flies the setpoints (the comparison of docs/autopilots.md §5b)
        output = "px4-attitude"
    return output, airframe, "ardupilot" if output.startswith("ardupilot") else "px4"


# ---------------------------------------------------------------------------------------------------- loader
@dataclass(frozen=True)
class RunInputs:
    """A run's scenario (command-line overrides applied), where its gains come from, and what departs from the
    built-in scenario (stated in metrics.json)."""

    scn: Scenario
    departures: dict
    gains_file: str | None = None       # a gains.json given with --gains; None: the scenario's control.gains
    use_cache: bool = True              # False (--no-cache): synthesized gains are solved, the cache is not used

    def gains(self) -> GainSet:
        return default_gains(self.scn, self.gains_file, use_cache=self.use_cache)


def load_inputs(ns: argparse.Namespace) -> RunInputs:
    """The scenario of ``--scenario`` with ``--seed``, ``--duration``, ``--gains`` and ``--no-cache`` applied
    (those a subcommand has). A design name (``hand``, ``synthesized``) becomes the scenario's ``control.gains``;
    anything else is a gains.json path."""
    scn = load_scenario(ns.scenario)
    if getattr(ns, "followers", None) is not None:
        scn = checked_followers(scn, ns.followers, f"mavform {getattr(ns, 'command', '')}".rstrip())
    seed, duration, gains = (getattr(ns, k, None) for k in ("seed", "duration", "gains"))
    if seed is not None:
        scn = dataclasses.replace(scn, seed=seed)
    if duration is not None:
        scn = dataclasses.replace(scn, duration_s=float(duration))
    gains_file = None
    if gains in GAINS_DESIGNS:
        scn = dataclasses.replace(scn, control=dataclasses.replace(scn.control, gains=gains))
    elif gains is not None:
        if not gains.strip():
            raise MavformError("--gains: expected 'synthesized', 'hand' or a gains.json path, got ''")
        gains_file = gains
    return RunInputs(scn, departures(scn, gains_file), gains_file, use_cache=not getattr(ns, "no_cache", False))


def checked_followers(scn: Scenario, n: int, prog: str, option: str = "--followers") -> Scenario:
    """:func:`mavform.scenario.with_followers_checked`, its dropped faults said in one stderr line."""
    out, dropped = with_followers_checked(scn, n, option)
    if dropped:
        print(f"{prog}: warning: {option} {n}: the scenario's faults on UAV {', '.join(map(str, dropped))} are not "
              f"flown (no such follower)", file=sys.stderr, flush=True)
    return out


def warn_beyond_authority(scn: Scenario, cmd: str, output: str | None = None, airframe: str | None = None
                          ) -> list[str]:
    """One stderr line per follower whose scheduled faults leave it less control authority than the formation
    needs (:mod:`mavform.authority`): the command cap, and on the realistic airframe (``output`` and
    ``airframe`` as given on the command line, resolved as :func:`resolve_output` does) its thrust against the
    drag. The run goes on (a user may mean to fly a collapse). Returns the lines."""
    from mavform.authority import authority, thrust_authority

    found = [authority(scn)]
    if resolve_output(scn, output, airframe)[1] == "realistic":
        from mavform.plant.airframe import AirframeParams

        found.append(thrust_authority(scn, AirframeParams().attitude_profile()))
    lines = [f"mavform {cmd}: warning: {a.describe(uav)}" for a in found for uav in a.beyond]
    for line in lines:
        print(line, file=sys.stderr, flush=True)
    return lines


def note_offline_airframe(scn: Scenario, cmd: str) -> str | None:
    """One stderr line if the scenario names an airframe or an output the offline loop does not fly: it flies the
    paper's point mass with acceleration commands (``mavform.reproduce``), whatever ``control.airframe`` and
    ``control.output`` say; those are flown over MAVLink by ``mavform demo``. Before, `reproduce --scenario
    scenarios/jsbsim-cub.toml` printed point-mass results without a word. Returns the line."""
    ctl = scn.control
    if ctl.airframe == "ideal" and ctl.output == "accel":
        return None
    named = [f"control.{k} = {v}" for k, v in (("airframe", ctl.airframe), ("output", ctl.output))
             if v not in ("ideal", "accel")]
    line = (f"mavform {cmd}: note: offline, every run flies the paper's point mass with acceleration commands; "
            f"this scenario's {' and '.join(named)} {'are' if len(named) > 1 else 'is'} flown over MAVLink by "
            f"`mavform demo --scenario FILE`")
    print(line, file=sys.stderr, flush=True)
    return line


def warn_unprofiled_airframe(scn: Scenario, cmd: str, output: str | None = None, airframe: str | None = None
                             ) -> str | None:
    """One stderr line if an attitude output flies a JSBSim aircraft the supervisor has no measured profile of
    (:func:`mavform.adapters.attitude.profile_for_airframe`: J3Cub only): the law's envelope and the funnel are then
    designed for the output's default airframe (the realistic Skywalker's), not for this one. Returns the line."""
    from mavform.adapters.attitude import profile_for_airframe

    output, airframe, _ = resolve_output(scn, output, airframe)
    if output == "accel" or not airframe.startswith("jsbsim:") or profile_for_airframe(airframe) is not None:
        return None
    line = (f"mavform {cmd}: warning: no attitude profile is measured for {airframe} (only jsbsim:J3Cub, "
            f"docs/jsbsim.md): the supervisor designs the law's envelope and funnels for the {output} output's "
            f"default airframe instead, not for this aircraft; the fleet flies it with "
            f"{'its tuned' if airframe.removeprefix('jsbsim:') in _tuned_models() else 'PX4 default'} "
            f"attitude-loop gains")
    print(line, file=sys.stderr, flush=True)
    return line


def _tuned_models() -> set[str]:
    from sitl.fw_attitude_loop import MODEL_GAINS

    return set(MODEL_GAINS)


def check_observer_interval(scn: Scenario, gains: GainSet, cmd: str) -> str | None:
    """The fault observer over events ``trigger.min_interval_s`` apart
    (:func:`mavform.core.observer.event_interval_radius`): a radius ≥ 1 diverges (refused, one line, exit 2: the
    estimates of a 0.5 s run reached 1e31 m/s², read by the supervisor as a loss of authority), one above
    :data:`~mavform.core.observer.EVENT_INTERVAL_MARGIN` keeps no margin (one stderr line; the run goes on).
    Each names the largest interval, a multiple of the sample period, that keeps the margin. Not for the
    paper's zero-order hold or the periodic rule (an event at every sample). Returns the warning line."""
    from mavform.core.formation import observer_gains
    from mavform.core.observer import EVENT_INTERVAL_MARGIN, event_interval_radius

    ctl = scn.control
    if ctl.trigger_hold != "model" or ctl.trigger == "periodic":
        return None
    L, G = observer_gains(scn, gains)
    amp = scn.observer_perturbation
    radius = event_interval_radius(L, G, scn.min_interval_s, amp)
    if radius <= EVENT_INTERVAL_MARGIN:
        return None
    k, good = 1, None
    while k * scn.dt_s < scn.min_interval_s - 1e-12:
        if event_interval_radius(L, G, k * scn.dt_s, amp) > EVENT_INTERVAL_MARGIN:
            break
        good, k = k * scn.dt_s, k + 1
    hint = (f"trigger.min_interval_s <= {good:g} s keeps a margin" if good is not None
            else "no shorter interval keeps a margin with these observer gains")
    what = (f"trigger.min_interval_s = {scn.min_interval_s:g}: over events that far apart the fault observer's "
            f"error {'grows' if radius >= 1 else 'barely shrinks'} (spectral radius {radius:.3g} per interval"
            f"{'' if radius >= 1 else f', above {EVENT_INTERVAL_MARGIN:g}'}; docs/control.md)")
    if radius >= 1.0:
        raise ScenarioError(f"{what}: its fault estimates diverge; {hint}")
    line = f"mavform {cmd}: warning: {what}: expect poor fault estimates; {hint}"
    print(line, file=sys.stderr, flush=True)
    return line


def warn_unstable_gains(scn: Scenario, gains: GainSet, cmd: str) -> str | None:
    """One stderr line if ``gains`` do not hold the law's sampled tracking loop at the scenario's period
    (:func:`mavform.core.gains.sampled_radius` ≥ 1: hand gains or a gains.json flown at a slower sampling or on
    another graph than they were made for). The run goes on. Returns the line."""
    radius = sampled_radius(gains, scn)
    if radius < 1.0:
        return None
    name = (f"the {gains.source} gains" if gains.source in GAINS_DESIGNS
            else f"the gains of {gains.source.removeprefix('file:')}")
    line = (f"mavform {cmd}: warning: {name} leave the law's sampled tracking loop unstable at "
            f"scenario.dt_s = {scn.dt_s:g} s (spectral radius {radius:.3g} >= 1 at the funnel's least gain, "
            f"under the scenario's gain perturbation): expect funnel violations; `mavform synthesize` finds "
            f"certified gains or says why there are none")
    print(line, file=sys.stderr, flush=True)
    return line


def departures(scn: Scenario, gains_file: str | None = None) -> dict:
    """What this run does differently from the built-in scenario: seed, duration, ``control.*``, the scenario
    file and a gains file."""
    ref = load_scenario(None)
    out = {}
    if scn.seed != ref.seed:
        out["seed"] = scn.seed
    if scn.duration_s != ref.duration_s:
        out["duration_s"] = scn.duration_s
    if scn.n_followers != ref.n_followers:
        out["followers"] = scn.n_followers
    for f in dataclasses.fields(Control):
        if getattr(scn.control, f.name) != getattr(Control(), f.name):
            out[f"control.{f.name}"] = getattr(scn.control, f.name)
    if scn.source != ref.source:
        out["scenario_file"] = scn.source
    if gains_file is not None:
        out["gains"] = gains_file
    return out
