"""The run matrix: the configurations the tables need and which table row reads which.

A table row names a run and, for swarm runs, a fusion method. Runs are values (frozen
dataclasses), so two rows that need the same configuration name the same run and it is flown
once: the paper's stage weights (0.1, 0.2, 0.3, 0.4) at L-F are the attention row of the
selectors table and the L-F row of the followers table; Hyb_Prob is SkySeg L-3F.

Selectors and stage weights are compared at L-F: on the 2x2 grid three followers refine three of
the four cells, so at L-3F the choice of cells hardly matters; with one follower the selector
decides which single cell gets detail.
"""

from __future__ import annotations

from dataclasses import dataclass

from skyseg_edge.config import BN_AGGREGATIONS, DEFAULT_LN_FORM, LN_FORMS, PAPER_BN_AGGREGATION
from skyseg_edge.evaluation.byzantine import ATTACKS
from skyseg_edge.pipeline import SelectionConfig
from skyseg_edge.protocol import PAPER_WIRE, WIRES
from skyseg_edge.selection import DEFAULT_TOKEN_SCORE, PAPER_STAGE_WEIGHTS, TOKEN_SCORES

#: Checkpoint roles (`models.DEFAULT_WEIGHTS`): the leader, DeepLabv3+ followers, SegFormer-B1 followers.
LEADER_ROLE = "leader"
DEEPLAB_ROLE = "follower"
SEGFORMER_ROLE = "follower-segformer"

#: Fusion methods (`fusion.FUSION_METHODS`); the mission default is probability comparison.
REPLACEMENT = "replacement"
PROBABILITY = "probability"

#: `SwarmRun.ln_form` of a leader that does not adapt while its followers do.
LN_OFF = "off"

#: The other two stage-weight settings of the paper's table "Impact of Weighting Factors".
UNIFORM_STAGE_WEIGHTS = (0.25, 0.25, 0.25, 0.25)
REVERSED_STAGE_WEIGHTS = (0.4, 0.3, 0.2, 0.1)


@dataclass(frozen=True)
class SwarmRun:
    """A leader with `followers` followers flown over one weather stream (InProcessSwarm's frame step).

    followers: 0 is the leader alone (its coarse map upsampled to the fused grid).
    follower_role: the followers' checkpoint role.
    adapt: LN adaptation on the leader and adaptation on the followers (cross-device BN for
    DeepLabv3+, local LN for SegFormer).
    bn_aggregation: how the followers combine their BN statistics with their peers'; the paper's
    mean unless a row says otherwise.
    bn_gate: each follower screens its peers' statistics with the BN gate (`adapt.gate`), as a
    node does by default; off in the paper-reproduction rows (it refuses nothing honest).
    byzantine: the attack (`byzantine.ATTACKS`) of the last follower on what it shares, "" for none.
    wire: the result wire the refinements cross before fusion (`protocol.WIRES`); the paper's
    unless a row says otherwise.
    share_statistics: the followers share their BN statistics with their peers (the paper's
    exchange); False: each adapts on its own statistics only.
    ln_form: how the leader reads the paper's LN adaptation (`config.LN_FORMS`), or `LN_OFF`: the
    leader does not adapt while its followers do (with `adapt`).
    """

    followers: int
    follower_role: str = DEEPLAB_ROLE
    selection: SelectionConfig = SelectionConfig()
    adapt: bool = True
    bn_aggregation: str = PAPER_BN_AGGREGATION
    bn_gate: bool = False
    byzantine: str = ""
    wire: str = PAPER_WIRE
    share_statistics: bool = True
    ln_form: str = DEFAULT_LN_FORM

    @property
    def leader_adapts(self) -> bool:
        return self.adapt and self.ln_form != LN_OFF

    @property
    def byzantine_id(self) -> int | None:
        """The faulty follower's id (the last one), None in an honest run."""
        return self.followers if self.byzantine else None


@dataclass(frozen=True)
class SingleUavRun:
    """One high-cost UAV segmenting the whole scene at the fused size with a follower-view
    checkpoint; without adaptation (the paper's baselines) unless `adapt`: then with the model's
    own test-time adaptation, alone (BN for DeepLabv3+ without peers, LN for SegFormer-B1)."""

    role: str
    adapt: bool = False


Run = SwarmRun | SingleUavRun


@dataclass(frozen=True)
class Row:
    """One table row: the method's name and where its numbers come from.

    fusion: how the run's refinements are fused; None for runs without refinements (leader
    only, single UAV).
    """

    method: str
    run: Run
    fusion: str | None = None

    def __post_init__(self) -> None:
        refines = isinstance(self.run, SwarmRun) and self.run.followers > 0
        if refines != (self.fusion is not None):
            raise ValueError(f"row {self.method!r}: a fusion method is needed exactly when followers refine cells")


@dataclass(frozen=True)
class Table:
    key: str
    title: str
    rows: tuple[Row, ...]


SKYSEG_L3F = SwarmRun(followers=3)
LEADER_ONLY = SwarmRun(followers=0)
SINGLE_UAV_SEGFORMER = SingleUavRun(SEGFORMER_ROLE)
SINGLE_UAV_DEEPLAB = SingleUavRun(DEEPLAB_ROLE)


def l_f(selection: SelectionConfig = SelectionConfig()) -> SwarmRun:
    """One leader, one follower."""
    return SwarmRun(followers=1, selection=selection)


#: The six tables of the evaluation, in report order.
TABLES: tuple[Table, ...] = (
    Table("overall", "Overall performance (SkySeg: L-3F, attention selection, probability fusion, adaptation on)", (
        Row("SegFormer-B1 (single UAV)", SINGLE_UAV_SEGFORMER),
        Row("DeepLabv3+ (single UAV)", SINGLE_UAV_DEEPLAB),
        Row("Leader only", LEADER_ONLY),
        Row("SkySeg L-3F", SKYSEG_L3F, PROBABILITY),
    )),
    Table("adaptation", "Test-time adaptation off vs on", (
        Row("SkySeg L-3F w/o adaptation", SwarmRun(followers=3, adapt=False), PROBABILITY),
        Row("SkySeg L-3F w/ adaptation", SKYSEG_L3F, PROBABILITY),
        Row("Leader only w/o adaptation", SwarmRun(followers=0, adapt=False)),
        Row("Leader only w/ adaptation", LEADER_ONLY),
    )),
    Table("followers", "Number of followers (attention selection, probability fusion, adaptation on)", (
        Row("L-F", l_f(), PROBABILITY),
        Row("L-2F", SwarmRun(followers=2), PROBABILITY),
        Row("L-3F", SKYSEG_L3F, PROBABILITY),
    )),
    Table("selectors", "Patch selectors at L-F (one follower: the selector decides which cell gets detail)", (
        Row("Attention", l_f(), PROBABILITY),
        Row("Random", l_f(SelectionConfig("random")), PROBABILITY),
        Row("Order", l_f(SelectionConfig("order")), PROBABILITY),
        Row("Reverse order", l_f(SelectionConfig("reverse")), PROBABILITY),
        Row("Entropy", l_f(SelectionConfig("entropy")), PROBABILITY),
        Row("Oracle", l_f(SelectionConfig("oracle")), PROBABILITY),
    )),
    Table("fusion", "Fusion methods at L-3F (Seg: SegFormer-B1 followers, Hyb: DeepLabv3+ followers)", (
        Row("Seg_Rep", SwarmRun(followers=3, follower_role=SEGFORMER_ROLE), REPLACEMENT),
        Row("Seg_Prob", SwarmRun(followers=3, follower_role=SEGFORMER_ROLE), PROBABILITY),
        Row("Hyb_Rep", SKYSEG_L3F, REPLACEMENT),
        Row("Hyb_Prob", SKYSEG_L3F, PROBABILITY),
    )),
    Table("weights", "Stage weights w1..w4 of the attention map at L-F", tuple(
        Row(f"w = ({', '.join(f'{w:g}' for w in weights)})", l_f(SelectionConfig(stage_weights=weights)), PROBABILITY)
        for weights in (PAPER_STAGE_WEIGHTS, UNIFORM_STAGE_WEIGHTS, REVERSED_STAGE_WEIGHTS)
    )),
)

#: The validation-split comparison behind the default per-token attention score (not one of the six).
TOKEN_SCORE_TABLE = Table("token_scores", "Per-token attention score at L-F (validation split)", tuple(
    Row(f"{token_score} (default)" if token_score == DEFAULT_TOKEN_SCORE else token_score,
        l_f(SelectionConfig(token_score=token_score)), PROBABILITY)
    for token_score in TOKEN_SCORES
))


#: The validation-split comparison behind the default BN aggregation, on honest data (not one of the six).
BN_AGGREGATION_TABLE = Table("bn_aggregation", "BN aggregation at L-3F, honest followers (validation split)", tuple(
    Row(rule, SwarmRun(followers=3, bn_aggregation=rule), PROBABILITY) for rule in BN_AGGREGATIONS
))

#: The defences of the byzantine table: (name, BN aggregation, BN gate). The first is no defence
#: (the paper's rule), the second a node's default.
BYZANTINE_DEFENCES = (("mean", "mean", False), ("mean + gate", "mean", True), ("median + gate", "median", True))

#: What each of SkySeg's adaptation mechanisms adds, isolated (not one of the six;
#: `skyseg-edge eval --mechanisms`): the followers' exchange of BN statistics against local
#: statistics only, and the single-UAV baselines with their own test-time adaptation beside the
#: paper's unadapted ones.
MECHANISMS_TABLE = Table("mechanisms", "Each adaptation mechanism isolated (L-3F exchange; single-UAV adaptation)", (
    Row("L-3F, BN statistics exchanged (the paper's)", SKYSEG_L3F, PROBABILITY),
    Row("L-3F, local BN statistics only", SwarmRun(followers=3, share_statistics=False), PROBABILITY),
    Row("SegFormer-B1 (single UAV), no adaptation", SINGLE_UAV_SEGFORMER),
    Row("SegFormer-B1 (single UAV), LN adaptation", SingleUavRun(SEGFORMER_ROLE, adapt=True)),
    Row("DeepLabv3+ (single UAV), no adaptation", SINGLE_UAV_DEEPLAB),
    Row("DeepLabv3+ (single UAV), BN adaptation", SingleUavRun(DEEPLAB_ROLE, adapt=True)),
))

#: The readings of the paper's LN adaptation (not one of the six; `skyseg-edge eval --ln-forms`;
#: `adapt.ln`): per channel (the default), the scalar re-standardisation, the LayerNorm normalising
#: with the running scalar statistics, and none, each on the leader alone (the map LN adaptation
#: makes); then L-3F with and without the leader's LN adaptation, its followers adapting their BN
#: statistics in both. The default is chosen on the validation split.
LN_FORMS_TABLE = Table("ln_forms", "Leader LN adaptation: each reading of the paper's formula", (
    *(Row(f"Leader only, LN {form}{' (default)' if form == DEFAULT_LN_FORM else ''}",
          SwarmRun(followers=0, ln_form=form)) for form in (LN_OFF, *LN_FORMS)),
    Row("L-3F, LN off", SwarmRun(followers=3, ln_form=LN_OFF), PROBABILITY),
    Row(f"L-3F, LN {DEFAULT_LN_FORM} (default)", SKYSEG_L3F, PROBABILITY),
))

#: The selectors where choice matters: at L-F and at L-3F, on the evaluation's grid (`--grid`;
#: on a 3x3 or 4x4 grid three followers still leave most cells to the leader). Not one of the
#: six; `skyseg-edge eval --selectors`.
SELECTOR_GRID_SELECTORS = ("attention", "random", "entropy", "oracle")
SELECTOR_GRID_TABLE = Table("selector_grid", "Patch selectors at L-F and L-3F on the evaluation's grid", tuple(
    Row(f"{name.capitalize()}, L-{'' if followers == 1 else followers}F",
        SwarmRun(followers=followers, selection=SelectionConfig(name)), PROBABILITY)
    for followers in (1, 3) for name in SELECTOR_GRID_SELECTORS
))

#: Streams that fly from clear into weather at the evaluation's onset frame (not one of the six;
#: `skyseg-edge eval --weather-switch`): with and without adaptation, scored after the onset,
#: with the frames each adapted row needs to recover (`tables.recovery_frames`).
WEATHER_SWITCH_TABLE = Table("weather_switch", "Flying into weather: mIoU after the onset, frames to recover", (
    Row("SkySeg L-3F w/ adaptation", SKYSEG_L3F, PROBABILITY),
    Row("SkySeg L-3F w/o adaptation", SwarmRun(followers=3, adapt=False), PROBABILITY),
    Row("Leader only w/ adaptation", LEADER_ONLY),
    Row("Leader only w/o adaptation", SwarmRun(followers=0, adapt=False)),
))

#: `eval --quick`, a smoke of every table on test data: the six and the ones that isolate a mechanism.
QUICK_TABLES: tuple[Table, ...] = (*TABLES, MECHANISMS_TABLE, LN_FORMS_TABLE, SELECTOR_GRID_TABLE,
                                   WEATHER_SWITCH_TABLE)

#: One byzantine follower at L-3F: each attack under each defence, beside the honest runs (not
#: one of the six; `skyseg-edge eval --byzantine`).
BYZANTINE_TABLE = Table("byzantine", "One byzantine follower at L-3F (follower 3 shares wrong BN statistics)", tuple(
    Row(f"{attack or 'honest'}, {name}",
        SwarmRun(followers=3, bn_aggregation=rule, bn_gate=gate, byzantine=attack), PROBABILITY)
    for attack in ("", *ATTACKS) for name, rule, gate in BYZANTINE_DEFENCES
))


#: The result wires at L-3F (not one of the six; `skyseg-edge eval --wires`): the compact wire's
#: 4-bit confidence against the paper's float32, fused by the same probability rule.
WIRE_TABLE = Table("wires", "Result wire at L-3F (paper: int16 + float32; compact: uint8 + 4-bit confidence, zstd)",
                   tuple(Row(wire, SwarmRun(followers=3, wire=wire), PROBABILITY) for wire in WIRES))


def runs_of(tables: tuple[Table, ...]) -> dict[Run, frozenset[str]]:
    """Every distinct run the tables read, with the fusion methods its rows need (none for
    runs without refinements)."""
    fusions: dict[Run, set[str]] = {}
    for table in tables:
        for row in table.rows:
            methods = fusions.setdefault(row.run, set())
            if row.fusion is not None:
                methods.add(row.fusion)
    return {run: frozenset(methods) for run, methods in fusions.items()}
