"""The panel's HTML: the mission table, the acoustic links, the applied faults, the events, the legend.

Each is a pure function of the state, returning the HTML string; :class:`HtmlPanel` sends a string to its
viser HTML element only when it changed. The ``class`` and ``data-*`` attributes are what the browser
tests read: keep them.
"""

from __future__ import annotations

import html
from collections.abc import Iterable, Mapping
from typing import Any

from fleet.wire.messages import FaultsApplied
from shoreside.scenarios import describe_spec
from shoreside.state import FleetState, VehicleState
from shoreside.ui.drawing import FATE_RGB, VehicleColours, css_rgb

__all__ = [
    "HtmlPanel",
    "applied_html",
    "events_html",
    "frame_table",
    "links_html",
    "mission_html",
    "vehicle_legend",
]


class HtmlPanel:
    """A viser HTML element whose content is sent only when it changes."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle
        self._shown: str | None = None

    def show(self, content: str) -> None:
        if self._shown != content:
            self._shown = content
            self.handle.content = content


def vehicle_legend(vehicles: Iterable[str], colours: VehicleColours) -> str:
    """Each vehicle's colour swatch, then the colours of the packets' fates."""
    items = "".join(
        f'<span style="margin-right:10px"><span style="display:inline-block;width:10px;height:10px;'
        f'background:{css_rgb(colours.of(n))}"></span> {html.escape(n)}</span>'
        for n in vehicles
    )
    fates = "".join(f'<span style="margin-right:8px;color:{css_rgb(c)}">■ {f}</span>' for f, c in FATE_RGB.items())
    return f'<div style="font-size:0.8em">{items}</div><div style="font-size:0.75em">packets: {fates}</div>'


def _vehicle_row(v: VehicleState, colours: VehicleColours) -> str:
    s = v.status
    alive = "●" if v.alive else "○"
    alive_c = "#2a2" if v.alive else "#c33"
    frac = v.map.covered_fraction if v.map is not None else (s.covered_fraction if s else 0.0)
    map_t = f"{v.map.t_s:.1f}" if v.map is not None else "-"
    truth = f"{v.truth_map.fraction_covered():.3f}" if v.truth_map is not None and v.truth is not None else "-"
    mode = html.escape(s.mode) if s is not None else "-"
    path = f"{s.path_length_m:.0f} m" if s is not None else "-"
    return (
        f'<tr data-vehicle="{html.escape(v.name)}" data-covered="{frac:.5f}" data-map-t="{map_t}">'
        f'<td style="color:{css_rgb(colours.of(v.name))}"><b>{html.escape(v.name)}</b></td>'
        f'<td style="color:{alive_c}">{alive}</td><td>{mode}</td>'
        f"<td>{100 * frac:.1f} %</td><td>{truth}</td><td>{path}</td></tr>"
    )


def _summary_line(st: FleetState) -> str:
    if st.summary is None:
        return ""
    return '<div style="color:#2a2"><b>Mission complete</b>: ' + ", ".join(
        f"{html.escape(n)} {d['covered_fraction']:.3f} covered in {d['duration_s']:.0f} s"
        for n, d in st.summary["vehicles"].items() if d["covered_fraction"] is not None
    ) + "</div>"


def mission_html(
    st: FleetState, *, wall_s: float, layer: str, colours: VehicleColours, feed_stats: Mapping[str, int]
) -> str:
    """The mission table: time, who is present, one row per vehicle, the summary when done, feed counters.

    ``data-mission-t`` (mission s), ``data-layer`` (the coverage layer shown) and ``data-transient`` (rings
    and marks still drawn) on the outer ``fleet-mission`` element; per vehicle ``data-covered`` and
    ``data-map-t`` (the time of the map drawn in the same pass).
    """
    rows = [_vehicle_row(v, colours) for v in st.vehicles.values()]
    emu = ", ".join(sorted(st.alive.get("emulator", ()))) or "none"
    sim = ", ".join(sorted(st.alive.get("sim", ()))) or "none"
    now = st.now_s(wall_s)
    fs = feed_stats
    return (
        f'<div style="font-size:0.85em" class="fleet-mission" data-mission-t="{now:.1f}" '
        f'data-layer="{html.escape(layer)}" data-transient="{len(st.rings) + len(st.marks)}">'
        f"<div>mission time <b>{now:,.0f} s</b> · time scale ×{st.time_scale:g} · emulator: {emu} · sim: {sim}</div>"
        '<table style="width:100%;border-collapse:collapse"><tr><th align=left>vehicle</th><th>alive</th>'
        "<th>mode</th><th>covered</th><th>truth</th><th>path</th></tr>"
        + "".join(rows)
        + f"</table>{_summary_line(st)}<div style='color:#888;font-size:0.85em'>received {fs['received_bytes'] / 1e6:.1f} MB, "
        f"rejected {fs['rejected']}, queue drops {fs.get('counted_queue_full', 0)}</div></div>"
    )


def _link_rows(st: FleetState) -> str:
    rows = []
    for (a, b), link in sorted(st.links.items()):
        reasons = ", ".join(f"{k} {n}" for k, n in link.drop_reasons.most_common(3))
        rows.append(
            f'<tr class="fleet-link" data-link="{html.escape(a)}>{html.escape(b)}" '
            f'data-delivered="{link.delivered}" data-dropped="{link.dropped}">'
            f"<td>{html.escape(a)} → {html.escape(b)}</td><td>{link.delivered}</td>"
            f"<td>{link.fates['partial'] + link.fates['range_only']}</td><td>{link.dropped}</td>"
            f'<td style="font-size:0.85em">{html.escape(reasons)}</td></tr>'
        )
    return "".join(rows) or "<tr><td colspan=5>no packets yet</td></tr>"


def _size_rows(st: FleetState, frame_bytes: Mapping[int, tuple[int, int]]) -> str:
    rows = []
    for sender, s in sorted(st.senders.items()):
        frames, fb = frame_bytes.get(s.rate, (0, 0))
        cap = frames * fb
        mean = s.bytes_total / s.accepted if s.accepted else 0.0
        pct = 100.0 * mean / cap if cap else 0.0
        rows.append(
            f"<tr><td>{html.escape(sender)}</td><td>{s.accepted}</td><td>{mean:.0f} / {s.max_bytes} B</td>"
            f"<td>{frames} × {fb} B (rate {s.rate})</td>"
            f'<td><div style="width:60px;height:8px;border:1px solid #888">'
            f'<div style="width:{min(pct, 100):.0f}%;height:100%;background:#3a7"></div></div></td></tr>'
        )
    return "".join(rows)


def links_html(st: FleetState, frame_bytes: Mapping[int, tuple[int, int]]) -> str:
    """Per directed link the copies delivered, partial or range-only, dropped and why (``tr.fleet-link``
    with ``data-link``, ``data-delivered``, ``data-dropped``); per sender its packets against the frames.

    Args:
        st: The state.
        frame_bytes: ``rate -> (frames, bytes per frame)`` of the modem.
    """
    return (
        '<div style="font-size:0.8em"><table style="width:100%"><tr><th align=left>link</th><th>delivered</th>'
        "<th>partial / range</th><th>dropped</th><th align=left>reasons</th></tr>"
        + _link_rows(st)
        + "</table><div style='margin-top:4px'><b>bytes per packet against the frame size</b></div>"
        '<table style="width:100%"><tr><th align=left>sender</th><th>sent</th><th>mean / max</th>'
        "<th>frames</th><th>fill</th></tr>" + _size_rows(st, frame_bytes) + "</table></div>"
    )


def applied_html(f: FaultsApplied | None) -> str:
    """The emulator's own answer (``fleet-faults-applied``, ``data-active``, ``data-request``), never the request."""
    if f is None:
        return '<div class="fleet-faults-applied" data-active="">applied: (no answer from the emulator yet)</div>'
    active = [describe_spec(s) for s in f.active]
    body = "<br>".join(html.escape(a) for a in active) or "no faults: the configured channel"
    err = "" if f.ok else f'<div style="color:#c33">last request refused: {html.escape(f.error or "")}</div>'
    return (
        f'<div class="fleet-faults-applied" data-active="{html.escape(" | ".join(active))}" '
        f'data-request="{html.escape(f.request_id)}" style="font-size:0.85em">'
        f"<b>applied by the emulator</b> (at {f.applied_at_s:.0f} s):<br>{body}{err}</div>"
    )


def events_html(events: Iterable[tuple[float, str]]) -> str:
    """The newest 60 of ``(mission s, text)`` events, newest first (``pre.fleet-events``)."""
    lines = [f"{t:8.1f} s  {html.escape(text)}" for t, text in list(events)[-60:]][::-1]
    return (
        '<pre class="fleet-events" style="font-size:0.72em;max-height:260px;overflow:auto;margin:0">'
        + "\n".join(lines)
        + "</pre>"
    )


def frame_table() -> dict[int, tuple[int, int]]:
    """``rate -> (frames, bytes per frame)`` of the WHOI Micro-Modem rates (what :func:`links_html` takes)."""
    from fleet.modem import MODEM_RATES

    return {r.rate: (r.frames, r.frame_bytes) for r in MODEM_RATES}
