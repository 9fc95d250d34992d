"""Coil drivers: where the loop's activations go, chosen by URL.

=================================  ==========================================
``twin://HOST:PORT``               the digital twin (``magman twin serve``)
``udp://HOST:PORT``                a module endpoint speaking the protocol over UDP
``serial:///dev/ttyX?baud=N``      an endpoint on a serial line (pyserial, COBS)
``null://``                        drives nothing, keeps what it was sent
=================================  ==========================================

Every protocol URL may add ``?check=0`` to skip the probe that ``configure``
makes to prove the modules are there, ``?wait_s=S`` to wait that long for
them (default 20 s for the twin, which may still be starting beside the run,
0.5 s for a device), and ``?modules=`` to address several modules behind the
endpoint (docs/protocol.md, section 9): ``modules=M`` splits the platform's
coils into M consecutive blocks (module m gets coils m K/M .. (m+1) K/M - 1),
``modules=0,1,4,5/2,3,6,7/8,9,12,13/10,11,14,15`` lists each module's platform
coils in its own order (``a-b`` is a range).  Several endpoints are several
URLs separated by spaces, each with its list: ``"udp://10.0.0.11:7700?modules=0,1,4,5
udp://10.0.0.12:7700?modules=2,3,6,7 ..."``; every coil belongs to one module.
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


def open_driver(url: str, n_coils: int) -> Driver:
    """The driver for ``url`` (not yet configured: use it as a context manager).

    Raises
    ------
    ValueError
        Unknown scheme, malformed URL, unknown option, device that cannot be opened.
    """
    parts = url.split()
    if len(parts) > 1:
        return _multi(parts, url, n_coils)
    url = url.strip()
    scheme = _scheme(url)
    if scheme == "null":
        from magman.drivers.null import NullDriver

        query_options(url, "driver", ())
        return NullDriver(n_coils)
    kind, target, q = _endpoint(url, scheme)
    groups = _modules(q, url, n_coils, multi=False)
    check, wait = _flag(q, "check", url), _wait(q, url, 20.0 if scheme == "twin" else 0.5)
    if kind == "udp":
        from magman.drivers.link import UdpDriver

        return UdpDriver(target[0], target[1], n_coils, url=url, check=check,
                         check_timeout_s=wait, modules=groups)
    from magman.drivers.link import SerialDriver

    return SerialDriver(target[0], target[1], n_coils, url=url, check=check,
                        check_timeout_s=wait, modules=groups)


def _scheme(url: str) -> str:
    scheme = urlsplit(url).scheme if "://" in url else ""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown driver URL scheme {scheme or url!r} in {url!r} "
                         f"(use {', '.join(s + '://' for s in SCHEMES)})")
    return scheme


def _endpoint(url: str, scheme: str) -> tuple[str, tuple, dict[str, str]]:
    """("udp", (host, port), options) or ("serial", (port, baud), options)."""
    if scheme in ("twin", "udp"):
        q = query_options(url, "driver", ("check", "wait_s", "modules"))
        return "udp", split_host_port(url, "driver"), q
    q = query_options(url, "driver", ("baud", "check", "wait_s", "modules"))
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
    return "serial", (port, baud), q


def _modules(q: dict[str, str], url: str, n_coils: int, multi: bool) -> list[list[int]] | None:
    """The ``modules=`` option: None (one module, every coil) or each module's coils."""
    v = q.get("modules")
    if v is None:
        if multi:
            raise ValueError(f"driver {url!r}: with several endpoints each needs "
                             "modules=COILS/COILS/... (its modules' platform coils)")
        return None
    v = v.strip()
    if v.isdigit():
        m = int(v)
        if multi:
            raise ValueError(f"driver {url!r}: modules={v}: with several endpoints list the "
                             "coils (modules=0,1,4,5/...)")
        if not 1 <= m <= 255 or n_coils % m:
            raise ValueError(f"driver {url!r}: modules={v} must be in 1..255 and divide the "
                             f"{n_coils} coils")
        k = n_coils // m
        if k > 256:
            raise ValueError(f"driver {url!r}: modules={v} gives {k} coils per module "
                             "(at most 256)")
        return [list(range(i * k, (i + 1) * k)) for i in range(m)]
    groups: list[list[int]] = []
    try:
        for g in v.split("/"):
            coils: list[int] = []
            for item in g.split(","):
                a, _, b = item.strip().partition("-")
                lo, hi = int(a), int(b) if b else int(a)
                coils.extend(range(lo, hi + 1))
            groups.append(coils)
    except ValueError:
        raise ValueError(f"driver {url!r}: modules={v!r}: expected a number of modules or "
                         "coil lists like 0,1,4,5/2,3,6,7") from None
    flat = [c for g in groups for c in g]
    bad = [c for c in flat if not 0 <= c < n_coils]
    if bad:
        raise ValueError(f"driver {url!r}: modules={v!r}: coil {bad[0]} is not one of the "
                         f"platform's 0..{n_coils - 1}")
    if len(set(flat)) != len(flat):
        dup = next(c for c in flat if flat.count(c) > 1)
        raise ValueError(f"driver {url!r}: modules={v!r}: coil {dup} is given twice")
    if not all(1 <= len(g) <= 256 for g in groups) or len(groups) > 255:
        raise ValueError(f"driver {url!r}: modules={v!r}: 1..255 modules of 1..256 coils")
    if not multi and len(flat) != n_coils:
        miss = sorted(set(range(n_coils)) - set(flat))
        raise ValueError(f"driver {url!r}: modules={v!r}: coil {miss[0]} belongs to no module")
    return groups


def _multi(parts: list[str], url: str, n_coils: int) -> Driver:
    """Several endpoints, each with its modules, as one driver."""
    from magman.drivers.link import ModuleSpec, ProtocolDriver, SerialLink, UdpLink

    links, specs, check, wait = [], [], True, 0.0
    try:
        for li, part in enumerate(parts):
            scheme = _scheme(part)
            if scheme == "null":
                raise ValueError(f"driver {url!r}: null:// cannot be one of several endpoints")
            kind, target, q = _endpoint(part, scheme)
            groups = _modules(q, part, n_coils, multi=True) or []
            check = check and _flag(q, "check", part)
            wait = max(wait, _wait(q, part, 20.0 if scheme == "twin" else 0.5))
            links.append(UdpLink(target[0], target[1], part) if kind == "udp"
                         else SerialLink(target[0], target[1], part))
            specs += [ModuleSpec(li, i, tuple(g)) for i, g in enumerate(groups)]
        return ProtocolDriver(links, specs, n_coils, url=" ".join(parts), check=check,
                              check_timeout_s=wait)
    except BaseException:
        for lk in links:
            lk.close()
        raise


def _flag(q: dict[str, str], key: str, url: str, default: bool = True) -> bool:
    v = q.get(key)
    if v is None:
        return default
    if v.lower() in ("1", "true", "yes", "on"):
        return True
    if v.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"driver {url!r}: {key} must be 0 or 1, got {v!r}")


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
