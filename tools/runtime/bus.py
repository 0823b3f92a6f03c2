"""Opening a CAN bus the way python-can users expect, with the loopback hub as the fallback.

Every node takes python-can's standard arguments: ``--interface``, ``--channel``, ``--bitrate`` and a
python-can configuration file or context (``~/can.conf``, ``CAN_INTERFACE``/``CAN_CHANNEL``/
``CAN_BITRATE`` environment variables). Only when none of them names an interface does a node
connect to the embedded loopback hub (``etv-hil hub``, python-can interface ``etvhub``) on
``127.0.0.1:54701``.
"""

from __future__ import annotations

import argparse
import configparser
import os
import socket
from dataclasses import dataclass
from pathlib import Path

import can
from etv_hil.tools.runtime.transports import DEFAULT_HUB_CHANNEL, parse_hub_channel


class BusOpenError(RuntimeError):
    """A bus that cannot be opened; the message names the interface and channel."""


class BusSettingsError(ValueError):
    """Bus options that cannot name a bus (an unknown interface, a missing configuration file, a
    channel the interface cannot read); the message names the option."""


@dataclass(frozen=True)
class BusSettings:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    config_file: str | None = None
    context: str | None = None

    def describe(self) -> str:
        return f"interface={self.interface or '(config)'} channel={self.channel or '(config)'}"


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("CAN bus (python-can)")
    group.add_argument(
        "--interface",
        "-i",
        help="python-can interface: socketcan, pcan, kvaser, vector, slcan, virtual, remote ...",
    )
    group.add_argument(
        "--channel", "-c", help="channel: vcan0, PCAN_USBBUS1, /dev/ttyACM0@115200, ws://host:port/ ..."
    )
    group.add_argument("--bitrate", "-b", type=int, help="bit rate in bit/s, e.g. 500000")
    group.add_argument("--bus-config", dest="bus_config", help="python-can configuration file")
    group.add_argument(
        "--bus-context", dest="bus_context", help="section of the python-can configuration file"
    )


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    settings = BusSettings(args.interface, args.channel, args.bitrate, args.bus_config, args.bus_context)
    check_settings(settings)
    return settings


def check_settings(settings: BusSettings) -> None:
    """What can be told about the bus options before a bus is opened: the interface is one python-can
    knows (its own or a plugin's), the configuration file exists, the bit rate is positive, and the
    embedded hub's channel reads as ``host:port``."""
    if settings.interface is not None and settings.interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise BusSettingsError(f"--interface {settings.interface!r}: not a python-can interface ({known})")
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            what = "is a folder" if path.is_dir() else "no such file"
            raise BusSettingsError(f"--bus-config {settings.config_file}: {what}")
    if settings.context is not None:
        _check_context(settings)
    if settings.bitrate is not None and settings.bitrate <= 0:
        raise BusSettingsError(f"--bitrate {settings.bitrate}: expected a positive bit rate in bit/s")
    # The hub's channel, named or the fallback when nothing else names an interface.
    if settings.channel is not None and (settings.interface == "etvhub" or not names_a_bus(settings)):
        try:
            parse_hub_channel(settings.channel)
        except ValueError as exc:
            raise BusSettingsError(f"--channel {settings.channel!r}: {exc}") from None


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
            f"--bus-context {settings.context}: cannot read {', '.join(files)}: {exc}"
        ) from None
    if not config.has_section(settings.context or ""):
        where = ", ".join(read) if read else f"no configuration file ({', '.join(files)})"
        raise BusSettingsError(f"--bus-context {settings.context}: no such section in {where}")


def resolve_config(settings: BusSettings) -> dict[str, object]:
    """Merge explicit settings with python-can's config files and environment; default to the hub."""
    explicit = {
        key: value
        for key, value in (
            ("interface", settings.interface),
            ("channel", settings.channel),
            ("bitrate", settings.bitrate),
        )
        if value is not None
    }
    try:
        return dict(
            can.util.load_config(path=settings.config_file, config=explicit, context=settings.context)
        )
    except can.exceptions.CanInterfaceNotImplementedError as exc:
        if "interface" in explicit or "None" not in str(exc):
            raise BusOpenError(f"cannot open CAN bus {settings.describe()}: {exc}") from None
    return {"interface": "etvhub", "channel": settings.channel or DEFAULT_HUB_CHANNEL} | (
        {"bitrate": settings.bitrate} if settings.bitrate else {}
    )


def bus_name(settings: BusSettings) -> str:
    """``interface channel`` as the settings resolve (options, python-can's configuration and
    environment, else the hub): how a node's start line and a run's summary name the bus."""
    config = resolve_config(settings)
    return f"{config.get('interface')} {config.get('channel')}"


def names_a_bus(settings: BusSettings) -> bool:
    """True if the options, python-can's configuration files or its environment variables name an
    interface: a run then puts its nodes on that bus instead of starting the embedded hub."""
    if settings.interface is not None:
        return True
    try:
        can.util.load_config(path=settings.config_file, context=settings.context)
    except can.exceptions.CanInterfaceNotImplementedError:
        return False
    return True


def node_arguments(settings: BusSettings) -> list[str]:
    """The bus options that put a node process on the bus ``settings`` names."""
    arguments: list[str] = []
    for option, value in (
        ("--interface", settings.interface),
        ("--channel", settings.channel),
        ("--bitrate", settings.bitrate),
        ("--bus-config", settings.config_file),
        ("--bus-context", settings.context),
    ):
        if value is not None:
            arguments += [option, str(value)]
    return arguments


def open_bus(settings: BusSettings | None = None, **overrides: object) -> can.BusABC:
    """Open the bus the settings describe (``overrides`` win, e.g. ``receive_own_messages``)."""
    settings = settings or BusSettings()
    config = resolve_config(settings) | overrides
    try:
        bus = can.Bus(**config)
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
