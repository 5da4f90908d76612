"""SQLAlchemy ORM models: a map row (with its learner state), its nodes and its edges."""

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Double,
    ForeignKey,
    Integer,
    LargeBinary,
    MetaData,
    String,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


#: A map's name: 1 to 200 characters, none of them a control character (C0, DEL or C1;
#: PostgreSQL's text cannot hold U+0000 at all).
NAME_MAX_LENGTH = 200
NAME_PATTERN = r"^[^\u0000-\u001f\u007f-\u009f]*$"


def utcnow() -> datetime:
    """The current time, timezone-aware in UTC."""
    return datetime.now(UTC)


class Base(DeclarativeBase):
    """Declarative base whose metadata carries the naming convention the migrations use."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Map(Base):
    """One learned map: its dimensions, TGNG parameters, learner state and version."""

    __tablename__ = "maps"
    # Never reuse the id of a deleted map: caches are keyed by (map id, version).
    __table_args__ = {"sqlite_autoincrement": True}

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(NAME_MAX_LENGTH))
    sensor_dim: Mapped[int] = mapped_column(Integer)
    motor_dim: Mapped[int] = mapped_column(Integer)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    # Rises by one with every committed change; readers compare it to their cached snapshot.
    version: Mapped[int] = mapped_column(BigInteger, default=1)
    n_nodes: Mapped[int] = mapped_column(Integer, default=0)
    n_edges: Mapped[int] = mapped_column(Integer, default=0)
    n_steps: Mapped[int] = mapped_column(BigInteger, default=0)
    # The rest of the learner's state beyond nodes, edges, params, dimensions and steps: the
    # scalars of tgng.state.TGNGState (error, previous winner and input, next edge id, ...) as
    # one JSON object, so a new scalar of the state needs no new column.
    learner: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Node(Base):
    """One node of a map: its index in the learner and its prototype vector."""

    __tablename__ = "nodes"

    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), primary_key=True)
    idx: Mapped[int] = mapped_column(Integer, primary_key=True)
    # float64 little-endian bytes of length 8 * sensor_dim: exact on every backend.
    prototype: Mapped[bytes] = mapped_column(LargeBinary)


class Edge(Base):
    """One undirected learner edge, keyed by its stable id, with its two directed halves."""

    __tablename__ = "edges"

    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), primary_key=True)
    # The learner's stable edge id (tgng.state.TGNGState.edge_ids): kept until the edge is
    # removed, never reused, so removing one edge rewrites no other row.
    id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=False)
    source: Mapped[int] = mapped_column(Integer)
    target: Mapped[int] = mapped_column(Integer)
    exp_forward: Mapped[float] = mapped_column(Double)
    exp_backward: Mapped[float] = mapped_column(Double)
    # Steps since the edge last learned (GNG edge ageing).
    age: Mapped[float] = mapped_column(Double)
    # float64 little-endian mean motor vectors, source->target and target->source.
    motor_forward: Mapped[bytes] = mapped_column(LargeBinary)
    motor_backward: Mapped[bytes] = mapped_column(LargeBinary)


class ApiKey(Base):
    """One API key: never the token itself, only its salted SHA-256 and a short prefix.

    A key is revoked, never deleted: once any row exists the service requires a key (see
    docs/security.md), so revoking the last key closes the service rather than opening it.
    """

    __tablename__ = "api_keys"
    __table_args__ = {"sqlite_autoincrement": True}

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(NAME_MAX_LENGTH))
    # The token's public part (``tgng_<prefix>_<secret>``): identifies it in listings and finds
    # its row; not a secret.
    prefix: Mapped[str] = mapped_column(String(16), unique=True)
    # Hex of 16 random bytes, and hex SHA-256 of salt + token.
    salt: Mapped[str] = mapped_column(String(32))
    token_hash: Mapped[str] = mapped_column(String(64))
    scope: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
