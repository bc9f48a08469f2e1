"""A mission's report: one self-contained HTML page (`skyseg-edge report RUN_DIR`).

`page.build_report(run_dir)` reads what a mission wrote (`summary.json`, `frames.jsonl`,
`leader.json`, `frames/*.png`, and any evaluation or bench JSON in the folder) and returns the
page; `charts` draws its charts with matplotlib (the optional `[report]` extra) as inline SVG.
Nothing on the page loads from the network: images are data URIs, charts inline SVG, the style
inline.
"""
