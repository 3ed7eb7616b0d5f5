"""report.html's words: the verdict panel, the note on how to read it, the audit table and
the figures under headings in words. The numbers in the formats of covplan.report.verdicts
(the terminal and audit.yaml's ``verdicts`` show the same strings). Plain strings; the 3-D
view comes in ready-made (covplan.report.report.html_page)."""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path

from covplan.report.verdicts import HOW_TO_READ, Verdict, degrees, metres, pct, reason_words

#: each figure's heading and a line on what it shows
FIGURE_TITLES = {
    "footprint": ("How well a camera sees a landmark from each place (Fig. 1)",
                  "The footprint value f around a sensor at the origin looking along +x, for a "
                  "landmark whose normal faces the sensor; the star marks the best place, D "
                  "in front of it."),
    "snapshots": ("Who holds which landmarks, over time (Fig. 2)",
                  "Landmarks coloured by the agent that holds them and each agent's pose at "
                  "six instants of the plan."),
    "coverage": ("Coverage while planning (Fig. 3)",
                 "Each agent's coverage and the total over the plan's time (negative: see How "
                 "to read this); grey lines mark exchanges that moved landmarks; below, the "
                 "landmarks each agent holds."),
    "trajectories": ("Paths and speeds: planned, smoothed and flown (Fig. 7)",
                     "Left: the planned paths (dashed), the smoothed references and the flown "
                     "track. Right: speeds against the speed bound."),
    "flight_coverage": ("Coverage along the paths flown (Fig. 8)",
                        "The coverage of each agent's final landmarks from its poses along "
                        "the flown paths (else the smoothed, else the planned ones)."),
    "reconfigurations": ("Team changes in flight",
                         "The coverage of the team present at each instant, each leave and "
                         "join marked where it was detected (dashed) and switched (solid)."),
}

STYLE = """
body{font-family:sans-serif;margin:2em;max-width:1400px;color:#1f2328}
td,th{padding:4px 10px;border-bottom:1px solid #ddd;text-align:left}
td{white-space:nowrap}
.verdicts{display:grid;grid-template-columns:repeat(auto-fit,minmax(300px,1fr));gap:12px}
.verdict{border-radius:8px;padding:10px 14px;border:2px solid}
.verdict h3{margin:0 0 6px 0;font-size:1.1em}
.verdict .level{font-weight:bold;text-transform:uppercase;margin-right:.5em}
.verdict ul{margin:6px 0;padding-left:1.2em}
.verdict .thresholds{font-size:.85em;color:#57606a;margin:4px 0 0 0}
.green{background:#dafbe1;border-color:#1a7f37}.green .level{color:#1a7f37}
.amber{background:#fff8c5;border-color:#bf8700}.amber .level{color:#9a6700}
.red{background:#ffebe9;border-color:#cf222e}.red .level{color:#cf222e}
.grey{background:#f6f8fa;border-color:#8c959f}.grey .level{color:#57606a}
.note{background:#f6f8fa;padding:8px 14px;border-radius:8px}
figure{margin:0}figcaption{color:#57606a;margin-bottom:6px}
"""

LEVEL_WORDS = {"green": "good", "amber": "check", "red": "failed", "grey": "not judged"}


def verdict_panel(verdicts: list[Verdict]) -> str:
    cards = []
    for v in verdicts:
        details = "".join(f"<li>{escape(d)}</li>" for d in v.details)
        cards.append(
            f'<div class="verdict {v.level}" data-verdict="{v.key}" data-level="{v.level}">'
            f'<h3><span class="level">{v.level} ({LEVEL_WORDS[v.level]})</span>'
            f"{escape(v.title)}</h3><div class=\"summary\">{escape(v.summary)}</div>"
            + (f"<ul>{details}</ul>" if details else "")
            + f'<p class="thresholds">{escape(v.thresholds)}</p></div>')
    return ('<section id="verdicts"><h2>Verdicts</h2><div class="verdicts">'
            + "".join(cards) + "</div></section>")


def how_to_read() -> str:
    return (f'<section id="how-to-read" class="note"><h2>How to read this</h2>'
            f"<p>{escape(HOW_TO_READ)}</p></section>")


def agent_table(audit_doc: dict, reasons: tuple[str, ...]) -> str:
    rows = []
    for a in audit_doc["agents"]:
        s, v = a["standoff"], a["view_angle_deg"]
        flag = " &#9888; outside the camera's band" if s.get("outside_band") else ""
        rows.append(
            f"<tr><td>{escape(a['name'])}</td><td>{a['landmarks']}</td>"
            f"<td>{metres(s['median'])} ({metres(s['min'])} to {metres(s['max'])}){flag}</td>"
            f"<td>{metres(s['D'])}</td><td>{degrees(v['median'])} / {degrees(v['p90'])}</td>"
            f"<td>{pct(a['seen_by_owner'])}</td>"
            + (f"<td>{pct(a['seen_by_owner_flown'])}</td>"
               if "seen_by_owner_flown" in a else "")
            + "".join(f"<td>{a.get('unseen_why', {}).get(k, '')}</td>" for k in reasons)
            + "</tr>")
    flown = any("seen_by_owner_flown" in a for a in audit_doc["agents"])
    head = ("<tr><th>agent</th><th>landmarks held</th><th>stand-off median (min to max)</th>"
            "<th>D</th><th>view angle median / 90th percentile</th><th>seen by owner</th>"
            + ("<th>seen by owner (flown)</th>" if flown else "")
            + "".join(f"<th>unseen: {reason_words(k)}</th>" for k in reasons) + "</tr>")
    return ('<section id="audit"><h2>Per agent: what each sees</h2><table>' + head
            + "".join(rows) + "</table></section>")


def figure_sections(images: dict[str, Path]) -> str:
    out = []
    for name, path in images.items():
        title, caption = FIGURE_TITLES.get(name, (name.replace("_", " "), ""))
        data = base64.b64encode(path.read_bytes()).decode()
        mime = "image/png" if path.suffix == ".png" else "image/svg+xml"
        out.append(f'<section class="figure" id="fig-{name}" data-figure="{name}">'
                   f"<h2>{escape(title)}</h2><figure><figcaption>{escape(caption)} "
                   f"({escape(path.name)})</figcaption>"
                   f'<img alt="{escape(title)}" src="data:{mime};base64,{data}" '
                   'style="max-width:100%"></figure></section>')
    return "".join(out)


def page(title: str, inputs: list[str], verdicts: list[Verdict], body: str) -> str:
    """The whole page: the title, the inputs, the verdicts first, then ``body``."""
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>{escape(title)}</title><style>{STYLE}</style></head><body>"
            f"<h1>{escape(title)}</h1>"
            f"<p>From {escape('; '.join(inputs))}</p>"
            + verdict_panel(verdicts) + how_to_read() + body + "</body></html>")
