"""The scenario's [dsi] table: Distributed Statistic Integration runs (paper Appendix A)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class DsiConfig(BaseModel):
    """DSI nodes accumulate sufficient statistics; an aggregator sums and solves W."""

    model_config = ConfigDict(extra="forbid")

    nodes: int = Field(3, ge=1, le=64, description="DSI node processes sharing the sessions")
