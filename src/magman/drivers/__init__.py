"""Coil drivers: where the loop's activations go, chosen by URL.

=================================  ==========================================
``twin://HOST:PORT``               the digital twin (``magman twin serve``)
``udp://HOST:PORT``                a device speaking the protocol over UDP
``serial:///dev/ttyX?baud=N``      a device on a serial line (pyserial, COBS)
``null://``                        drives nothing, keeps what it was sent
=================================  ==========================================

Every URL may add ``?check=0`` to skip the round trip that ``configure``
makes to prove the device is there, and ``?wait_s=S`` to wait that long for
it (default 20 s for the twin, which may still be starting beside the run,
0.5 s for a device).
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from magman.drivers.base import Driver, DriverStatus

SCHEMES = ("twin", "udp", "serial", "null")
"""Driver URL schemes."""

__all__ = ["Driver", "DriverStatus", "SCHEMES", "open_driver", "query_options", "split_host_port"]


def split_host_port(url: str, what: str) -> tuple[str, int]:
    """(host, port) of ``scheme://HOST:PORT``; ValueError naming ``what`` and the URL."""
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536:
        raise ValueError(f"{what} {url!r}: expected {parts.scheme}://HOST:PORT")
    return parts.hostname, port


def query_options(url: str, what: str, allowed: tuple[str, ...]) -> dict[str, str]:
    """The ``?key=value`` options of ``url`` (last one wins); ValueError naming ``what``,
    the URL and the first unknown option."""
    q = {k: v[-1] for k, v in parse_qs(urlsplit(url).query, keep_blank_values=True).items()}
    bad = sorted(set(q) - set(allowed))
    if bad:
        raise ValueError(f"{what} {url!r}: unknown option {bad[0]!r} "
                         f"(known: {', '.join(allowed) or 'none'})")
    return q


def _flag(q: dict[str, str], key: str, url: str, default: bool = True) -> bool:
    v = q.get(key)
    if v is None:
        return default
    if v.lower() in ("1", "true", "yes", "on"):
        return True
    if v.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"driver {url!r}: {key} must be 0 or 1, got {v!r}")


def open_driver(url: str, n_coils: int) -> Driver:
    """The driver for ``url`` (not yet configured: use it as a context manager).

    Raises
    ------
    ValueError
        Unknown scheme, malformed URL, unknown option, device that cannot be opened.
    """
    scheme = urlsplit(url).scheme if "://" in url else ""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown driver URL scheme {scheme or url!r} in {url!r} "
                         f"(use {', '.join(s + '://' for s in SCHEMES)})")
    if scheme == "null":
        from magman.drivers.null import NullDriver

        query_options(url, "driver", ())
        return NullDriver(n_coils)
    if scheme in ("twin", "udp"):
        from magman.drivers.link import UdpDriver

        q = query_options(url, "driver", ("check", "wait_s"))
        host, port = split_host_port(url, "driver")
        wait = _wait(q, url, 20.0 if scheme == "twin" else 0.5)
        return UdpDriver(host, port, n_coils, url=url, check=_flag(q, "check", url),
                         check_timeout_s=wait)
    from magman.drivers.link import SerialDriver

    q = query_options(url, "driver", ("baud", "check", "wait_s"))
    parts = urlsplit(url)
    port = parts.path if not parts.netloc else parts.netloc + parts.path
    if not port:
        raise ValueError(f"driver {url!r}: expected serial:///dev/ttyX?baud=N")
    try:
        baud = int(q.get("baud", "921600"))
    except ValueError:
        raise ValueError(f"driver {url!r}: baud must be an integer, got {q['baud']!r}") from None
    if baud <= 0:
        raise ValueError(f"driver {url!r}: baud must be positive, got {baud}")
    return SerialDriver(port, baud, n_coils, url=url, check=_flag(q, "check", url),
                        check_timeout_s=_wait(q, url, 0.5))


def _wait(q: dict[str, str], url: str, default: float) -> float:
    if "wait_s" not in q:
        return default
    try:
        v = float(q["wait_s"])
    except ValueError:
        v = float("nan")
    if not (v > 0 and v < 3600):
        raise ValueError(f"driver {url!r}: wait_s must be a number of seconds in (0, 3600), "
                         f"got {q['wait_s']!r}")
    return v
