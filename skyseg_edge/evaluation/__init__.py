"""The paper's tables on the synthetic test split: the in-process pipeline over a stream of scenes.

- `matrix`: the run configurations and which table row reads which;
- `byzantine`: what a faulty follower shares in place of its BN statistics;
- `runs`: flying the runs over one weather stream, sharing what is provably identical;
- `evaluate`: every weather, progress, fresh models per (run, weather);
- `latency`: the TX2 latency column; `tables`: the tables and the claims they should show;
- `report`: Markdown, JSON and the git commit; `figure`: the bar charts.

docs/evaluation.md describes the tables, the methods and the run matrix.
"""

from skyseg_edge.evaluation.evaluate import (
    Evaluation,
    EvaluationError,
    EvaluationSettings,
    evaluate,
    load_checkpoints,
    roles_needed,
)
from skyseg_edge.evaluation.matrix import (
    BN_AGGREGATION_TABLE,
    BYZANTINE_TABLE,
    LN_FORMS_TABLE,
    MECHANISMS_TABLE,
    QUICK_TABLES,
    SELECTOR_GRID_TABLE,
    TABLES,
    TOKEN_SCORE_TABLE,
    WEATHER_SWITCH_TABLE,
    WIRE_TABLE,
    Row,
    SingleUavRun,
    SwarmRun,
    Table,
    runs_of,
)
from skyseg_edge.evaluation.runs import WeatherStream
from skyseg_edge.evaluation.tables import build_tables, claims

__all__ = [
    "BN_AGGREGATION_TABLE",
    "BYZANTINE_TABLE",
    "LN_FORMS_TABLE",
    "MECHANISMS_TABLE",
    "QUICK_TABLES",
    "SELECTOR_GRID_TABLE",
    "TABLES",
    "TOKEN_SCORE_TABLE",
    "WEATHER_SWITCH_TABLE",
    "WIRE_TABLE",
    "Evaluation",
    "EvaluationError",
    "EvaluationSettings",
    "Row",
    "SingleUavRun",
    "SwarmRun",
    "Table",
    "WeatherStream",
    "build_tables",
    "claims",
    "evaluate",
    "load_checkpoints",
    "roles_needed",
    "runs_of",
]
