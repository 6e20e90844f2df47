// The connection report (threadgauge report ID --out FILE.pdf). Reads everything from
// data.json (the report's ReportData) and the plots from *.svg; no text is built here but
// labels.
#let d = json("data.json")
#let fail-red = rgb("#a00000")
#let pass-green = rgb("#0b5d1e")
#let mono(s) = text(font: "DejaVu Sans Mono", size: 7.6pt, s)

#set document(title: d.title + " " + d.inspection)
#set page(
  paper: "a4",
  margin: (x: 1.5cm, top: 1.4cm, bottom: 1.7cm),
  footer: context [
    #set text(size: 7.5pt, fill: luma(80))
    #d.title, inspection #d.inspection #h(1fr) page #counter(page).display("1 of 1", both: true)
  ],
)
#set text(font: ("Libertinus Serif", "DejaVu Sans Mono"), size: 9.5pt, lang: "en")
#set par(justify: false)
#show heading: it => block(above: 1.0em, below: 0.5em, width: 100%, stroke: (bottom: 0.6pt + luma(120)), inset: (bottom: 2pt))[
  #text(size: 11.5pt, weight: "bold", it.body)
]

#let missing(body) = block(
  width: 100%,
  inset: 8pt,
  fill: luma(248),
  stroke: (paint: luma(120), thickness: 0.6pt, dash: "dashed"),
  body,
)

#let verdict-box = {
  let fail = d.verdict == "fail"
  box(
    inset: (x: 10pt, y: 7pt),
    stroke: if fail { 2.5pt + fail-red } else { 1.2pt + black },
    text(
      size: 18pt,
      weight: "bold",
      fill: if fail { fail-red } else if d.verdict == "pass" { pass-green } else { black },
      d.verdict_text,
    ),
  )
}

#grid(
  columns: (1fr, auto),
  column-gutter: 12pt,
  [
    #text(size: 16pt, weight: "bold", d.title) \
    Inspection #mono(d.inspection) \
    Disposition in force: *#d.disposition*
  ],
  align(right + top, verdict-box),
)

= Traceability
#let short = d.trace.filter(f => f.value.len() <= 34)
#let long = d.trace.filter(f => f.value.len() > 34)
#grid(
  columns: (auto, 1fr, auto, 1fr),
  column-gutter: 7pt,
  row-gutter: 4.5pt,
  ..short.map(f => (text(weight: "bold", f.label), mono(f.value))).flatten()
)
#v(2pt)
#grid(
  columns: (auto, 1fr),
  column-gutter: 7pt,
  row-gutter: 4.5pt,
  ..long.map(f => (text(weight: "bold", f.label), mono(f.value))).flatten()
)

#if d.notes.len() > 0 [
  = Notes
  #for n in d.notes [- #n
  ]
]

= Verdict per element
#let cell(e, s) = if e.status == "fail" { text(weight: "bold", s) } else { s }
#let elements-table(rows, with-nominal) = {
  let fails = rows.map(e => e.status == "fail")
  let head = if with-nominal {
    ([*Element*], [*Value*], [*Nominal*], [*Lower limit*], [*Upper limit*], [*Margin*], [*Uncertainty (1σ)*], [*Unit*], [*Result*])
  } else {
    ([*Element*], [*Where*], [*Value*], [*Lower limit*], [*Upper limit*], [*Margin*], [*Unit*], [*Result*])
  }
  table(
    columns: if with-nominal { (1fr, auto, auto, auto, auto, auto, auto, auto, auto) } else { (1fr, auto, auto, auto, auto, auto, auto, auto) },
    align: (x, y) => if x == 0 or x == head.len() - 1 or (not with-nominal and x == 1) { left + horizon } else { right + horizon },
    stroke: 0.5pt + luma(150),
    inset: (x: 4pt, y: 3.5pt),
    fill: (x, y) => if y == 0 { luma(228) } else if fails.at(y - 1) { rgb("#fbe3e3") },
    table.header(..head),
    ..rows.map(e => {
      let name = if with-nominal and e.place != "" { e.name + " (" + e.place + ")" } else { e.name }
      if with-nominal {
        (cell(e, name), cell(e, mono(e.value)), mono(e.nominal), mono(e.lower), mono(e.upper), cell(e, mono(e.margin)), mono(e.uncertainty), e.unit, cell(e, e.status_text))
      } else {
        (cell(e, name), e.place, cell(e, mono(e.value)), mono(e.lower), mono(e.upper), cell(e, mono(e.margin)), e.unit, cell(e, e.status_text))
      }
    }).flatten()
  )
}
#elements-table(d.elements, true)
#text(size: 8pt, fill: luma(60))[Margin: distance to the nearer limit, negative outside it. Failing elements first.]

#if d.details_judged > 0 [
  = Windows and teeth
  #if d.details.len() > 0 [
    #d.details_failed of #d.details_judged judged windows and teeth fail#if d.details_failed > d.details.len() [ (the first #d.details.len() listed)]:
    #elements-table(d.details, false)
  ] else [
    All #d.details_judged judged windows and teeth are within their limits (PASS ✔).
  ]
]

#if d.capture_figures.len() > 0 [
  = Capture figures
  #grid(
    columns: (auto, 1fr, auto, 1fr),
    column-gutter: 7pt,
    row-gutter: 4.5pt,
    ..d.capture_figures.map(f => (text(weight: "bold", f.label), mono(f.value))).flatten()
  )
]

= Lead
#if d.scan != none [
  #image("lead.svg", width: 100%)
  #image("cumulative.svg", width: 100%)
] else [
  #missing[Lead per tooth, 1 in windows and cumulative lead: #d.scan_note.]
]

= Pitch diameter and taper
#if d.scan != none [
  #image("pitch_diameter.svg", width: 100%)
] else [
  #missing[Pitch diameter along z: #d.scan_note.]
]

= Thread height
#if d.scan != none [
  #image("height.svg", width: 100%)
] else [
  #missing[Thread height per tooth: #d.scan_note.]
]

= Wall profiles
#if d.walls.len() > 0 [
  #image("walls.svg", width: 100%)
] else [
  #missing[No wall profiles: #d.frame_note]
]

= Frame
#if d.frame != none [
  #image("frame.png", width: 100%)
  #text(size: 8.5pt)[#d.frame.caption]
] else [
  #missing[No frame: #d.frame_note]
]
#if d.frame_note != none and d.frame != none [
  #text(size: 8.5pt)[#d.frame_note]
]

#v(1em)
#text(size: 8pt, fill: luma(60), d.generated)
