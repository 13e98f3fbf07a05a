"""Endpoint ids of the drives' firmware, for reads and writes through ``RxSdo`` / ``TxSdo``.

ODrive publishes the endpoints of each firmware release as ``flat_endpoints.json``::

    {"fw_version": "...", "endpoints": {"axis0.config.watchdog_timeout":
                                        {"id": 153, "type": "float", "access": "rw"}, ...}}

:class:`EndpointTable` reads that file (``[can] endpoints_file`` in the robot file) and
converts values to and from the 32-bit ``Value`` field of the SDO frames. The ids differ
between releases, so none are built in for real drives; the simulated drives bring their
own table (:meth:`EndpointTable.simulated`).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from mpc4wis.errors import ConfigurationError

__all__ = [
    "WATCHDOG_ENABLE",
    "WATCHDOG_TIMEOUT",
    "Endpoint",
    "EndpointTable",
    "watchdog_problem",
]

#: The endpoints the loop reads before arming (the drive's command watchdog).
WATCHDOG_ENABLE = "axis0.config.enable_watchdog"
WATCHDOG_TIMEOUT = "axis0.config.watchdog_timeout"

#: struct formats of the endpoint types that fit the 4-byte ``Value`` field.
_FORMATS = {
    "bool": "<?",
    "uint8": "<B",
    "int8": "<b",
    "uint16": "<H",
    "int16": "<h",
    "uint32": "<I",
    "int32": "<i",
    "float": "<f",
}


@dataclass(frozen=True)
class Endpoint:
    """One endpoint: its id and value type (a key of ODrive's type names)."""

    name: str
    id: int
    type: str

    def to_raw(self, value: float | bool) -> int:
        """Return ``value`` as the unsigned 32-bit ``Value`` field."""
        data = struct.pack(_FORMATS[self.type], value)
        return int.from_bytes(data.ljust(4, b"\0"), "little")

    def from_raw(self, raw: int) -> float:
        """Return the endpoint's value from the unsigned 32-bit ``Value`` field."""
        fmt = _FORMATS[self.type]
        data = int(raw).to_bytes(4, "little")[: struct.calcsize(fmt)]
        return float(struct.unpack(fmt, data)[0])


@dataclass(frozen=True)
class EndpointTable:
    """The endpoints of one firmware release (only those whose type fits an SDO frame)."""

    source: str
    endpoints: Mapping[str, Endpoint]

    def __getitem__(self, name: str) -> Endpoint:
        """Return the endpoint ``name``."""
        try:
            return self.endpoints[name]
        except KeyError:
            raise ConfigurationError(
                f"{self.source}: no endpoint {name!r} (or its type does not fit a CAN frame); "
                "use the flat_endpoints.json of the drives' firmware release"
            ) from None

    def __contains__(self, name: object) -> bool:
        """Return True when ``name`` is an endpoint of the table."""
        return name in self.endpoints

    @classmethod
    def from_mapping(cls, data: Any, source: str) -> EndpointTable:
        """Build the table from the parsed JSON of a ``flat_endpoints.json``.

        Raises
        ------
        ConfigurationError
            When the file has no ``endpoints`` object or an entry lacks an integer ``id``
            (0..65535) or a ``type``.
        """
        entries = data.get("endpoints") if isinstance(data, Mapping) else None
        if not isinstance(entries, Mapping):
            raise ConfigurationError(
                f"{source}: expected a JSON object with an 'endpoints' object (ODrive's "
                "flat_endpoints.json layout)"
            )
        table: dict[str, Endpoint] = {}
        for name, entry in entries.items():
            ident = entry.get("id") if isinstance(entry, Mapping) else None
            kind = entry.get("type") if isinstance(entry, Mapping) else None
            if isinstance(ident, bool) or not isinstance(ident, int) or not 0 <= ident < 65536:
                raise ConfigurationError(
                    f"{source}: endpoint {name!r}: expected an integer 'id' in 0..65535, "
                    f"got {ident!r}"
                )
            if not isinstance(kind, str):
                raise ConfigurationError(f"{source}: endpoint {name!r}: no 'type'")
            if kind in _FORMATS:
                table[str(name)] = Endpoint(str(name), ident, kind)
        return cls(source, table)

    @classmethod
    def from_json(cls, path: str | Path) -> EndpointTable:
        """Read a ``flat_endpoints.json``.

        Raises
        ------
        ConfigurationError
            When the file cannot be read or is not such a file.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigurationError(
                f"endpoints file {str(path)!r}: cannot be read ({exc})"
            ) from exc
        except json.JSONDecodeError as exc:
            raise ConfigurationError(
                f"endpoints file {str(path)!r}: not JSON (line {exc.lineno}: {exc.msg})"
            ) from exc
        return cls.from_mapping(data, f"endpoints file {str(path)!r}")

    @classmethod
    def simulated(cls) -> EndpointTable:
        """Return the table of the simulated drives (shipped with the package)."""
        text = resources.files("mpc4wis.can").joinpath("sim_endpoints.json").read_text("utf-8")
        return cls.from_mapping(json.loads(text), "the simulated drives' endpoints")


def watchdog_problem(enabled: float | None, timeout_s: float | None, bound_s: float) -> str:
    """Return why a drive's watchdog is not acceptable ("" when it is).

    Parameters
    ----------
    enabled, timeout_s
        The values read from the drive (None: no answer).
    bound_s
        The longest acceptable timeout in [s].
    """
    if enabled is None or timeout_s is None:
        return "no answer to the watchdog read"
    if not enabled:
        return "watchdog off (axis0.config.enable_watchdog = false)"
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        return f"watchdog timeout {timeout_s!r} (0 disables it)"
    if timeout_s > bound_s + 1e-6:
        return (
            f"watchdog timeout {timeout_s:g} s is longer than [can].drive_watchdog_s = "
            f"{bound_s:g} s"
        )
    return ""
