"""Service settings, read from the environment (prefix ``TGNG_``) through a cached accessor."""

from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the service can be configured with."""

    model_config = SettingsConfigDict(env_prefix="TGNG_", extra="ignore")

    database_url: str = Field(
        "sqlite:///./tgng.sqlite",
        description="SQLAlchemy URL: SQLite file by default; postgresql+psycopg://... for many.",
    )
    auto_migrate: bool = Field(
        True,
        description="Run `alembic upgrade head` on start; if false, refuse an old schema.",
    )
    max_observations: int = Field(
        100_000, ge=1, description="Most observations accepted in one ingest request (413 past it)."
    )
    max_body_bytes: int = Field(
        64 * 1024 * 1024,
        ge=1024,
        description="Largest request body accepted, in bytes (413 past it).",
    )
    max_inflated_body_bytes: int = Field(
        256 * 1024 * 1024,
        ge=1024,
        description="Largest snapshot import body accepted once a Content-Encoding: gzip body "
        "is inflated, in bytes (413 past it, refused while inflating); every other route "
        "inflates at most max_body_bytes.",
    )
    max_nodes_import: int = Field(
        1_000_000, ge=1, description="Most nodes accepted in an imported snapshot (413 past it)."
    )
    max_degree_import: int = Field(
        1000,
        ge=1,
        description="Most neighbours of one node in an imported map, or after an ingest "
        "(422 degree_too_large past it): the learner keeps a dense row of that width per node.",
    )
    body_timeout_s: float = Field(
        10.0,
        gt=0,
        description="Longest wait for the next part of a request body (408 past it).",
    )
    max_k: int = Field(1000, ge=1, description="Largest k accepted by /locate.")
    max_table_cells: int = Field(
        10_000,
        ge=1,
        description="Most cells (sources times targets) of one /table request "
        "(413 table_too_large past it).",
    )
    max_table_targets: int = Field(
        100,
        ge=1,
        description="Most distinct target nodes (each a goal field of its own) of one /table "
        "request (413 table_too_large past it).",
    )
    max_reachable_nodes: int = Field(
        10_000,
        ge=1,
        description="Most candidate nodes (each a goal field of its own) that one /reachable "
        "bound may take in (413 reachable_too_large past it).",
    )
    max_reachable_effort_nodes: int = Field(
        200,
        ge=1,
        description="Most candidate nodes of one /reachable bound when the constraints have "
        "effort > 0, as each is then a full search (413 reachable_too_large past it).",
    )
    max_render_nodes: int = Field(
        20_000,
        ge=1,
        description="Most nodes of a map that GET /render.svg draws "
        "(413 render_too_large past it).",
    )
    plan_cache_size: int = Field(
        256,
        ge=0,
        description="Goal activations kept per map version for /act and /plan (fewer on a "
        "map so large that they would take more than 256 MB).",
    )
    sqlite_busy_timeout_s: float = Field(
        60.0, gt=0, description="How long a SQLite writer waits for the write lock."
    )
    pool_size: int = Field(
        20,
        ge=1,
        description="Connections kept open in each of a worker's two pools (sessions, and "
        "one-statement reads).",
    )
    pool_max_overflow: int | None = Field(
        None,
        ge=0,
        description="Connections each pool may open beyond pool_size on a burst (closed "
        "when returned); unset: as many as pool_size.",
    )
    pool_timeout_s: float = Field(
        30.0,
        gt=0,
        description="How long a request waits for a pooled connection when all are in use "
        "(503 database_busy past it).",
    )
    auth_cache_ttl_s: float = Field(
        5.0,
        gt=0,
        description="How long a worker trusts its cached verdict on an API key (a revocation "
        "takes effect within it), and its answer to whether any key exists.",
    )
    insecure: bool = Field(
        False,
        description="While no API key exists, serve requests without a key on any address, "
        "not only on loopback (tgng serve --insecure).",
    )
    cors_origins: str = Field(
        "",
        description="Comma-separated origins a browser may call the API from ('*': any); "
        "empty (the default): no CORS headers.",
    )
    rate_limit_per_s: float = Field(
        0.0,
        ge=0,
        description="Requests per second per API key in each worker (429 past it); 0: no limit.",
    )
    rate_limit_burst: int = Field(
        50, ge=1, description="Requests one key may make at once before the rate applies."
    )
    max_in_flight: int = Field(
        0,
        ge=0,
        description="Requests a worker serves at once (503 overloaded past it); 0: no limit.",
    )


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings; tests call ``get_settings.cache_clear()`` to re-read them."""
    return Settings()
