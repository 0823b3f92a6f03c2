"""Opening a CAN bus the way python-can users expect, with the loopback hub as the fallback.

Every node takes python-can's standard arguments (those of python-can's own tools): ``--interface``,
``--channel``, ``--bitrate``, ``--fd``, ``--data-bitrate``, ``--timing KEY=VALUE ...``, any
interface's own keyword by a repeated ``--bus-arg KEY=VALUE``, and a python-can configuration file
and section (``--bus-config``, ``--bus-context``). Where the settings come from, first match wins
for each key:

1. the command line: the options above, then the ``--bus-config`` file (its ``--bus-context``
   section, then ``[default]``);
2. with ``from_config`` (a node command, ``etv-hil ecu``, ``plant``, ``testbench``, ``diag``, by
   default; any other with ``--bus-from-config``): python-can's environment (``CAN_INTERFACE``,
   ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``, each also with ``_CONTEXT``) and its
   configuration files (``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``, the later
   replacing the earlier), as ``can.util.load_config`` orders them;
3. nothing names an interface: the embedded loopback hub (``etv-hil hub``, python-can interface
   ``etvhub``) on ``127.0.0.1:54701``.

So a configuration file or the environment never moves ``etv-hil run`` or ``demo`` (which start
their own loop) onto an adapter; a command that does take its bus from them alone says so on its
first line (``source_line``). Every value is checked before a bus is opened, wherever it came
from, and a bad one is one line naming its source (``BusSettingsError``).
"""

from __future__ import annotations

import argparse
import configparser
import json
import os
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from etv_hil.tools.runtime.transports import DEFAULT_HUB_CHANNEL, parse_hub_channel


class BusOpenError(RuntimeError):
    """A bus that cannot be opened; the message names the interface and channel."""


class BusSettingsError(ValueError):
    """Bus options that cannot name a bus (an unknown interface, a missing configuration file, a
    channel the interface cannot read); the message names the option, variable or file."""


IN_PROCESS_INTERFACES = ("virtual",)
"""python-can interfaces whose bus lives inside one process: a loop runs on them only in one
process (``--in-process``, ``HilLoop``), its nodes cannot meet there across processes."""

_VALUE_OPTIONS = ("interface", "channel", "bitrate", "data_bitrate")
"""The settings an option with a value gives, by python-can's keyword (the option: ``_option``)."""


def _option(key: str) -> str:
    return f"--{key.replace('_', '-')}"


_INTEGER_KEYS = ("bitrate", "data_bitrate", "port", "f_clock")
_ENVIRONMENT = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


@dataclass(frozen=True)
class BusSettings:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    config_file: str | None = None
    context: str | None = None
    fd: bool | None = None
    data_bitrate: int | None = None
    timing: tuple[tuple[str, int], ...] = ()
    """python-can's ``--timing``: the fields of a ``can.BitTiming`` (``f_clock``, ``brp``, ``tseg1``
    ...) or ``can.BitTimingFd`` (``nom_*``, ``data_*``)."""
    bus_args: tuple[tuple[str, str], ...] = ()
    """The interface's own keywords (``--bus-arg KEY=VALUE``), as text: python-can casts them."""
    from_config: bool = False
    """Also take settings from python-can's environment and configuration files."""
    sources: dict[str, str] = field(default_factory=dict, compare=False, hash=False)

    def describe(self) -> str:
        return f"interface={self.interface or '(config)'} channel={self.channel or '(config)'}"


def add_bus_arguments(parser: argparse.ArgumentParser, from_config: bool = False) -> None:
    """python-can's bus options; ``from_config``: whether the command takes its bus from
    python-can's environment and configuration files by default (a node's command does)."""
    group = parser.add_argument_group("CAN bus (python-can)")
    group.add_argument(
        "--interface",
        "-i",
        help="python-can interface: socketcan, pcan, kvaser, vector, slcan, virtual, remote ...",
    )
    group.add_argument(
        "--channel", "-c", help="channel: vcan0, PCAN_USBBUS1, /dev/ttyACM0@115200, ws://host:port/ ..."
    )
    group.add_argument("--bitrate", "-b", type=_positive_bitrate, help="bit rate in bit/s, e.g. 500000")
    group.add_argument("--fd", action="store_true", default=None, help="CAN FD (python-can's fd=True)")
    group.add_argument(
        "--data-bitrate", "--data_bitrate", type=_positive_bitrate, help="CAN FD data phase bit rate in bit/s"
    )
    group.add_argument(
        "--timing",
        nargs="+",
        metavar="KEY=VALUE",
        type=_timing_field,
        help="bit timing, e.g. f_clock=8000000 brp=1 tseg1=5 tseg2=2 sjw=1 (CAN FD: nom_* and data_*)",
    )
    group.add_argument(
        "--bus-arg",
        action="append",
        metavar="KEY=VALUE",
        type=_bus_arg,
        default=[],
        help="a keyword of the interface, e.g. --bus-arg app_name=CANoe (repeatable)",
    )
    group.add_argument("--bus-config", dest="bus_config", help="python-can configuration file")
    group.add_argument(
        "--bus-context", dest="bus_context", help="section of the python-can configuration file"
    )
    where = "the default" if from_config else "not by default"
    group.add_argument(
        "--bus-from-config",
        action=argparse.BooleanOptionalAction,
        default=from_config,
        help="take the bus from python-can's environment (CAN_INTERFACE ...) and configuration files "
        f"(~/can.conf ...) when the options do not name one ({where} for this command)",
    )


def _positive_bitrate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a bit rate in bit/s, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive bit rate in bit/s, got {text!r}")
    return value


def _key_value(text: str) -> tuple[str, str]:
    key, separator, value = text.partition("=")
    if not separator or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, value


def _timing_field(text: str) -> tuple[str, int]:
    key, value = _key_value(text)
    try:
        return key, int(value.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: expected an integer, got {value!r}") from None


def _bus_arg(text: str) -> tuple[str, str]:
    key, value = _key_value(text)
    if key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing"):
        raise argparse.ArgumentTypeError(f"{key}: has an option of its own ({_option(key)})")
    return key, value


def settings_from_args(args: argparse.Namespace, in_process: bool = False) -> BusSettings:
    """The bus settings of a command's options, checked; a bus taken from python-can's environment
    or configuration files alone is named on stderr first (``source_line``). Unless the command
    runs its loop ``in_process``, a bus that lives in one process (``virtual``) is refused: nodes
    in other processes would never hear each other, a lockstep run would stall."""
    settings = BusSettings(
        args.interface,
        args.channel,
        args.bitrate,
        args.bus_config,
        args.bus_context,
        fd=getattr(args, "fd", None),
        data_bitrate=getattr(args, "data_bitrate", None),
        timing=tuple(getattr(args, "timing", None) or ()),
        bus_args=tuple(getattr(args, "bus_arg", None) or ()),
        from_config=bool(getattr(args, "bus_from_config", False)),
    )
    check_settings(settings)
    if not in_process:
        check_across_processes(settings)
    line = source_line(settings)
    if line is not None:
        print(line, file=sys.stderr, flush=True)
    return settings


def check_across_processes(settings: BusSettings | None, option: str = "--interface") -> None:
    """Refuse a bus that lives in one process for nodes that run in processes of their own."""
    if is_in_process(settings):
        assert settings is not None
        source = _naming(settings.sources.get("interface", option), "interface").replace(
            "--interface", option
        )
        raise BusSettingsError(
            f"{source} virtual: python-can's virtual bus lives inside one process, so nodes in other "
            "processes never hear each other; run the whole loop in one process (--in-process, or "
            "the pytest plugin's default), or meet on the embedded hub or udp_multicast"
        )


def check_settings(settings: BusSettings) -> None:
    """Everything that can be told about the bus before it is opened, wherever each value came from
    (an option, the ``--bus-config`` file, python-can's environment or files): the interface is one
    python-can knows (its own or a plugin's), the files exist and parse, bit rates are positive
    integers, the timing is complete, and the embedded hub's channel reads as ``host:port``."""
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            what = "is a folder" if path.is_dir() else "no such file"
            raise BusSettingsError(f"--bus-config {settings.config_file}: {what}")
    if settings.context is not None:
        _check_context(settings)
    if settings.bitrate is not None and settings.bitrate <= 0:
        raise BusSettingsError(f"--bitrate {settings.bitrate}: expected a positive bit rate in bit/s")
    if settings.timing:
        _timing(settings.timing)
    resolve_config(settings)


def _check_context(settings: BusSettings) -> None:
    """A context (section) no configuration file holds: python-can would ignore it silently and the
    node would go on the hub instead of the bus the user meant."""
    files = (
        [settings.config_file]
        if settings.config_file is not None
        else [os.path.expanduser(path) for path in can.util.CONFIG_FILES]
    )
    config = configparser.ConfigParser()
    try:
        read = config.read(files)
    except (configparser.Error, UnicodeDecodeError) as exc:
        raise BusSettingsError(
            f"--bus-context {settings.context}: cannot read {', '.join(files)}: {_one_line(exc)}"
        ) from None
    if not config.has_section(settings.context or ""):
        where = ", ".join(read) if read else f"no configuration file ({', '.join(files)})"
        raise BusSettingsError(f"--bus-context {settings.context}: no such section in {where}")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _file_sections(path: str, label: str, context: str | None) -> Iterator[tuple[str, dict[str, str]]]:
    """A configuration file's settings, the context's section before ``[default]``, each with the
    label a message names it by."""
    config = configparser.ConfigParser(interpolation=None)
    config.optionxform = str  # type: ignore[assignment,method-assign]  # python-can keeps the case
    try:
        config.read(path, encoding="utf-8")
    except (configparser.Error, UnicodeDecodeError, OSError) as exc:
        raise BusSettingsError(f"{label}: not a python-can configuration file: {_one_line(exc)}") from None
    for section in dict.fromkeys((context or "default", "default")):
        if config.has_section(section):
            yield f"{label} [{section}]", dict(config.items(section))


def _environment(context: str | None) -> Iterator[tuple[str, dict[str, object]]]:
    for suffix in dict.fromkeys((f"_{context}" if context else "", "")):
        name = f"CAN_CONFIG{suffix}"
        text = os.environ.get(name)
        if text:
            try:
                values = json.loads(text)
            except ValueError as exc:
                raise BusSettingsError(f"{name}: not JSON: {_one_line(exc)}") from None
            if not isinstance(values, dict):
                raise BusSettingsError(f"{name}: expected a JSON object of bus settings, got {text[:40]!r}")
            yield name, values
        for key, variable in _ENVIRONMENT.items():
            value = os.environ.get(variable + suffix)
            if value:
                yield variable + suffix, {key: value}


def _sources(settings: BusSettings) -> Iterator[tuple[str, dict[str, object]]]:
    """Every source of settings, highest precedence first (the module docstring's order)."""
    for key, value in settings.bus_args:
        yield f"--bus-arg {key}", {key: can.util.cast_from_string(value)}
    for key in (*_VALUE_OPTIONS, "fd"):
        value = getattr(settings, key)
        if value is not None:
            yield _option(key), {key: value}
    if settings.timing:
        yield "--timing", {"timing": _timing(settings.timing)}
    if settings.config_file is not None:
        yield from _file_sections(settings.config_file, settings.config_file, settings.context)
    if settings.from_config:
        yield from _environment(settings.context)
        # python-can reads its files in order, a later one replacing the earlier: the last wins.
        for path in reversed(can.util.CONFIG_FILES):
            expanded = os.path.expanduser(path)
            if os.path.isfile(expanded):
                yield from _file_sections(expanded, path, settings.context)


def _timing(fields: tuple[tuple[str, int], ...]) -> can.BitTiming | can.BitTimingFd:
    values = dict(fields)
    kind = can.BitTimingFd if any(key.startswith(("nom_", "data_")) for key in values) else can.BitTiming
    try:
        return kind(**values, strict=False)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise BusSettingsError(
            f"--timing {' '.join(f'{k}={v}' for k, v in fields)}: {_one_line(exc)}"
        ) from None


def _naming(source: str, key: str) -> str:
    """How a message names a setting: its option or variable (``--bitrate``, ``CAN_BITRATE``), or
    the key in its file or JSON (``~/can.conf [default]: bitrate``)."""
    if source.startswith("--") or (source.startswith("CAN_") and not source.startswith("CAN_CONFIG")):
        return source
    return f"{source}: {key}"


def _checked(key: str, value: object, source: str) -> object:
    """One setting's value as python-can takes it, or one line naming where it came from."""
    where = _naming(source, key)
    if isinstance(value, str):
        value = can.util.cast_from_string(value)
    if key == "interface":
        if value not in can.interfaces.VALID_INTERFACES:
            known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
            raise BusSettingsError(f"{where} {value!r}: not a python-can interface ({known})")
    elif key in _INTEGER_KEYS:
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise BusSettingsError(f"{where} {value!r}: expected a positive integer")
    elif key == "fd" and not isinstance(value, bool | int):
        raise BusSettingsError(f"{where} {value!r}: expected true or false")
    return value


def resolve_config(settings: BusSettings) -> dict[str, object]:
    """The keyword arguments of ``can.Bus`` the settings resolve to (the module docstring's
    precedence), checked; the embedded hub when nothing names an interface. ``settings.sources``
    is filled with where each key came from."""
    config: dict[str, object] = {}
    sources = settings.sources
    sources.clear()
    for source, values in _sources(settings):
        for key, value in values.items():
            key = "interface" if key == "bustype" else key
            if key not in config:
                config[key] = _checked(key, value, source)
                sources[key] = source
    if "timing" not in config:
        # python-can builds a timing from a file's or the environment's complete set of fields.
        for fields in _TIMING_FIELDS:
            if fields <= config.keys():
                timing = tuple((key, config[key]) for key in sorted(fields))
                config["timing"] = _timing(timing)  # type: ignore[arg-type]
                break
    if config.get("fd") is not None:
        config["fd"] = bool(config["fd"])
    if config.get("interface") is None:
        config["interface"] = "etvhub"
        config.setdefault("channel", DEFAULT_HUB_CHANNEL)
        sources["interface"] = "the default (the embedded hub)"
    if config["interface"] == "etvhub" and config.get("channel") is not None:
        try:
            parse_hub_channel(str(config["channel"]))
        except ValueError as exc:
            where = _naming(sources.get("channel", "--channel"), "channel")
            raise BusSettingsError(f"{where} {config['channel']!r}: {exc}") from None
    return config


_TIMING_FIELDS = (
    frozenset(
        {"f_clock"}
        | {f"{phase}_{name}" for phase in ("nom", "data") for name in ("brp", "tseg1", "tseg2", "sjw")}
    ),
    frozenset({"f_clock", "brp", "tseg1", "tseg2", "sjw", "nof_samples"}),
)
"""The fields of a ``can.BitTimingFd`` and of a ``can.BitTiming``, as python-can reads them."""


def bus_name(settings: BusSettings) -> str:
    """``interface channel`` as the settings resolve (options, python-can's configuration and
    environment, else the hub): how a node's start line and a run's summary name the bus."""
    config = resolve_config(settings)
    return f"{config.get('interface')} {config.get('channel')}"


def names_a_bus(settings: BusSettings) -> bool:
    """True if the settings name an interface (the options, the ``--bus-config`` file, or with
    ``from_config`` python-can's environment and files): a run then puts its nodes on that bus
    instead of starting the embedded hub."""
    resolve_config(settings)
    # A channel alone names the embedded hub's (a hub already running there).
    return not settings.sources["interface"].startswith("the default") or "channel" in settings.sources


def source_line(settings: BusSettings) -> str | None:
    """One line naming the bus when python-can's environment or configuration files alone chose
    its interface (not an option of the command line): said before the command uses it."""
    config = resolve_config(settings)
    source = settings.sources.get("interface", "")
    if (
        source.startswith("--")
        or source.startswith("the default")
        or (settings.config_file is not None and source.startswith(settings.config_file))
    ):
        return None
    origins = ", ".join(f"{key} from {where}" for key, where in settings.sources.items())
    return (
        f"etv-hil: using the CAN bus {config['interface']} {config.get('channel')} of python-can's "
        f"configuration ({origins}); --no-bus-from-config ignores it"
    )


def is_in_process(settings: BusSettings | None) -> bool:
    """True if the settings name a bus that lives in one process (python-can's ``virtual``)."""
    return settings is not None and resolve_config(settings)["interface"] in IN_PROCESS_INTERFACES


def node_arguments(settings: BusSettings) -> list[str]:
    """The bus options that put a node process on the bus ``settings`` names."""
    arguments: list[str] = []
    options = [(_option(key), getattr(settings, key)) for key in _VALUE_OPTIONS]
    for option, value in (
        *options,
        ("--bus-config", settings.config_file),
        ("--bus-context", settings.context),
    ):
        if value is not None:
            arguments += [option, str(value)]
    if settings.fd:
        arguments.append("--fd")
    if settings.timing:
        arguments += ["--timing", *(f"{key}={value}" for key, value in settings.timing)]
    for key, value in settings.bus_args:
        arguments += ["--bus-arg", f"{key}={value}"]
    arguments.append("--bus-from-config" if settings.from_config else "--no-bus-from-config")
    return arguments


HUB_WAIT_S = 10.0
"""How long a node started before its hub (``etv-hil hub &`` then a node) tries to reach it."""
HUB_INTERFACES = ("etvhub", "remote")
HUB_RETRY_S = 0.1


def open_bus(
    settings: BusSettings | None = None,
    wait_s: float = 0.0,
    waiting: Callable[[str], None] | None = None,
    cancelled: Callable[[], bool] = lambda: False,
    **overrides: object,
) -> can.BusABC:
    """Open the bus the settings describe (``overrides`` win, e.g. ``receive_own_messages``). A hub
    (``etvhub``, ``remote``) that does not answer yet is tried again for up to ``wait_s``, and
    ``waiting`` is told so once, in one line: a node started just before its hub then finds it."""
    settings = settings or BusSettings()
    config = resolve_config(settings) | overrides
    deadline = time.monotonic() + wait_s
    told = False
    while True:
        try:
            return _open(config)
        except BusOpenError as exc:
            if config.get("interface") not in HUB_INTERFACES or cancelled():
                raise
            if time.monotonic() >= deadline:
                if told:
                    raise BusOpenError(f"{exc} (waited {wait_s:g} s)") from None
                raise
            if waiting is not None and not told:
                waiting(f"waiting up to {wait_s:g} s for the hub: {exc}")
            told = True
            time.sleep(HUB_RETRY_S)  # a poll of a peer to come, bounded by the deadline above


def _open(config: dict[str, object]) -> can.BusABC:
    try:
        # The configuration is resolved above, each value checked: python-can must not merge its
        # environment and files into it again.
        bus = can.Bus(ignore_config=True, **config)  # type: ignore[arg-type]
    except Exception as exc:  # python-can backends raise anything from OSError to their own errors
        hint = (
            " (is a hub running? start one with `etv-hil hub`)"
            if config.get("interface") in ("etvhub", "remote")
            else ""
        )
        where = f"interface={config.get('interface')} channel={config.get('channel')}"
        raise BusOpenError(f"cannot open CAN bus {where}: {exc}{hint}") from None
    _disable_nagle(bus)
    return bus


def _disable_nagle(bus: can.BusABC) -> None:
    """python-can-remote's client leaves Nagle's algorithm on: small frames then wait for the peer's
    delayed ACK, stalling a 1 ms loop by up to 40 ms. Its server side already sets TCP_NODELAY."""
    connection = getattr(bus, "socket", None)
    if isinstance(connection, socket.socket) and connection.family in (socket.AF_INET, socket.AF_INET6):
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


FOREIGN_NODE_TIMEOUT_S = 10.0
"""How long a loop in one process on python-can's virtual bus waits, in wall time, for a frame of a
node outside the loop (the user's python-can code on the channel) before it calls the loop stalled."""


def in_process_buses(settings: BusSettings | None, count: int) -> tuple[list[can.BusABC], str, float | None]:
    """``count`` ends of one channel in this process, one per node of a loop run in one thread: the
    lean ``DirectBus`` of a private channel, or, when ``settings`` name python-can's ``virtual``
    bus, each node on its own ``can.Bus(interface="virtual", channel=NAME)``, where any python-can
    code of the process joins them. Also where the nodes run (a run's ``transport``) and how long
    the loop waits for a foreign node's frame (``InProcessLockstep``): None on a private channel,
    where there is none."""
    from etv_hil.tools.runtime.transports.direct import DirectBus

    if settings is None:
        channel = f"etv-hil-{uuid.uuid4().hex}"
        return [DirectBus(channel) for _ in range(count)], "direct (in process)", None
    check_settings(settings)
    if not is_in_process(settings):
        raise BusSettingsError(
            f"{settings.describe()}: a loop in one process runs on python-can's virtual bus "
            "(interface virtual) or on its own in-process bus"
        )
    config = resolve_config(settings)
    channel = config.get("channel") or VIRTUAL_DEFAULT_CHANNEL
    buses = [open_bus(settings, channel=channel, receive_own_messages=False) for _ in range(count)]
    return buses, f"virtual {channel} (in process)", FOREIGN_NODE_TIMEOUT_S


VIRTUAL_DEFAULT_CHANNEL = "channel-0"
"""python-can's own default channel of the virtual bus."""


def discard_buffered(bus: can.BusABC, limit_s: float) -> int:
    """Read and drop what ``bus`` received before its node listened; return how many frames.

    A node that opens its bus and then spends a while starting (imports, a peer process, reading
    files) finds frames it never asked for in the bus's receive buffer. Taken as live they mislead
    it; on a socket (udp_multicast, SocketCAN) the buffer is also bounded, and a full one makes
    the kernel drop the next frame, however fresh. ``limit_s`` bounds the reading, so that a bus
    that never runs dry (traffic faster than it is read) still lets the node go on."""
    deadline = time.monotonic() + limit_s
    dropped = 0
    while time.monotonic() < deadline and bus.recv(timeout=0) is not None:
        dropped += 1
    return dropped
