"""The scenario's [dsi] table as the DSI robots read it (paper Appendix A)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_NODES = 64  # DSI node processes of one run


class DsiConfig(BaseModel):
    """DSI nodes accumulate sufficient statistics; an aggregator (or every peer) sums, solves W.

    The work is cut into units: the first `sessions` training sessions (date order), each cut
    into `shards` parts (unit u = session u // shards, part u % shards). Unit u goes to node
    u mod nodes; with `late_join_after` = s > 0 the last node starts only after s sessions,
    and the units before go round robin to the others.
    """

    model_config = ConfigDict(extra="forbid")

    nodes: int = Field(3, ge=1, le=MAX_NODES, description="DSI node processes sharing the sessions")
    shards: int = Field(1, ge=1, le=64, description="parts each session's frames are cut into")
    late_join_after: int = Field(
        0, ge=0, le=24, description="the last node joins after this many sessions (0: never)")
    topology: Literal["star", "p2p"] = Field(
        "star", description="star: nodes send to an aggregator; p2p: nodes fetch each other's")
    sessions: int = Field(25, ge=1, le=25, description="first N training sessions, date order")
    backbone: Literal["netvlad", "anyloc", "mixvpr"] = Field(
        "netvlad", description="simulated descriptor the fleet uses")
    pattern: int = Field(1, ge=1, le=32, description="S2 Pattern whose classes are learned")
    lam: float = Field(1.0, gt=0, le=1e6, description="ridge lambda, added once at solve time")
    # Checked against the learners installed (agents.learning.analytic.dsi_learner) by the
    # scenario (fleet.scenario.schema.Scenario) and again where W is solved.
    learner: str = Field("ridge", description="what W is solved with from the statistics: "
                         "ridge (Appendix A), or an installed learner plugin")
    train_per_session: int = Field(200, ge=1, le=100_000, description="train frames drawn")
    test_per_session: int = Field(80, ge=1, le=100_000, description="test frames drawn")
    labels: Literal["truth", "grid_truth", "teacher", "ccl_teacher"] = Field(
        "truth", description="truth: one-hot labels; grid_truth: one-hot labels of the grid "
        "classes (the CCL teachers' class space); teacher: a ridge teacher's soft labels; "
        "ccl_teacher: the CCL teachers' class probability maps (grid classes)")
    tau: float | None = Field(None, gt=0, le=1e3,
                              description="entropy filter H(P) < tau (teachers)")
    ccl_scenario: int = Field(0, ge=0, le=5, description="ccl_teacher: scenario j whose "
                              "teachers 1..3 label the frames (node k asks 1 + k mod 3)")
    teacher_session: int = Field(
        0, ge=0, le=24, description="training session the teacher's ridge model is fit on")
    temperature: float = Field(0.05, gt=0, le=100, description="teacher softmax temperature")
    allow_raw: bool = Field(
        False, description="send raw X, Y while smaller than dense sums (features leave)")
    min_class_count: int = Field(
        2, ge=1, le=10_000, description="allow_raw = false: a class enters an update only "
        "with this many pending samples (Q's column of a lone sample is that sample)")
    districts: int = Field(
        0, ge=0, le=25, description="class-incremental: the campus cut into this many "
        "districts, sessions dealt to them in date order, a session keeps its district's "
        "frames (experiment.class_incremental_tasks); 0: domain-incremental")
    buffer: int = Field(
        0, ge=0, le=16384, description="ACIL-REG's feature enhancement: statistics of "
        "ReLU(x B), B [D, buffer] from buffer_seed (acil_reg.RandomBuffer); 0: of x itself")
    buffer_seed: int = Field(0, ge=0, le=2**32 - 1, description="seed of the buffer layer B, "
                             "shared by the whole fleet")
    keep_models: bool = Field(
        False, description="star: the supervisor fetches the aggregator's W at every "
        "evaluation and writes them to models.npz (studies evaluate them)")
    eval_every: int = Field(
        0, ge=0, le=25, description="also adopt W and evaluate after every k-th session")
    check_psd: bool = Field(True, description="aggregator: PSD test of every dense message")
    w_rtol: float = Field(1e-12, gt=0, le=1e-3, description="fleet W vs centralised W bound")
    table: bool = Field(False, description="also compute the learners' table (in-process)")
    table_backbones: list[Literal["netvlad", "anyloc", "mixvpr"]] = Field(
        default_factory=lambda: ["netvlad", "anyloc", "mixvpr"], min_length=1)
    table_descriptor_dim: int = Field(
        4096, ge=16, le=16384, description="descriptor_dim of the table's world")

    @model_validator(mode="after")
    def _consistent(self) -> DsiConfig:
        if self.nodes > self.sessions * self.shards:
            raise ValueError(f"nodes ({self.nodes}) must not exceed sessions x shards "
                             f"({self.sessions} x {self.shards}): every node needs a unit "
                             "of work (raise [dsi] shards to cut sessions into parts)")
        if self.late_join_after:
            if self.nodes < 2 or self.late_join_after >= self.sessions:
                raise ValueError("late_join_after needs at least 2 nodes and must be below "
                                 "sessions")
            if set(self.assignment().values()) != set(range(self.nodes)):
                raise ValueError(f"with late_join_after = {self.late_join_after} some node "
                                 "gets no unit of work: lower nodes or raise sessions/shards")
        if self.tau is not None and self.labels in ("truth", "grid_truth"):
            raise ValueError("tau filters teacher labels: set labels = 'teacher' or "
                             "'ccl_teacher'")
        if self.districts > self.sessions:
            raise ValueError(f"districts ({self.districts}) must not exceed sessions "
                             f"({self.sessions}): every district needs a session")
        if self.learner == "acil-reg" and not self.buffer:
            raise ValueError("learner 'acil-reg' learns on its buffer layer: set [dsi] buffer "
                             "(its width E, e.g. 2 x descriptor_dim)")
        if self.keep_models and self.topology != "star":
            raise ValueError("keep_models fetches the aggregator's W: topology = 'star'")
        if len(set(self.table_backbones)) != len(self.table_backbones):
            raise ValueError("table_backbones repeat")
        return self

    @property
    def units(self) -> int:
        return self.sessions * self.shards

    def unit(self, u: int) -> tuple[int, int]:
        """(session index, shard) of unit u."""
        return divmod(u, self.shards)

    def assignment(self) -> dict[int, int]:
        """unit index -> node index (round robin; before the late node joins, over the others;
        with one shard a unit is a session)."""
        early = self.late_join_after * self.shards
        return {u: u % (self.nodes - 1) if u < early else u % self.nodes
                for u in range(self.units)}

    @property
    def late_node(self) -> int | None:
        """Index of the node that joins late (None: all start together)."""
        return self.nodes - 1 if self.late_join_after else None
