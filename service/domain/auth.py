"""Who may call what: scopes, the scope each request needs, the per-process key cache, and the
per-key rate limit. No HTTP here: service.api.security applies these to requests.

Scopes nest: ``admin`` ⊇ ``write`` ⊇ ``read``. A key's verdict (its scope, or "no such key")
is cached per process for ``ttl_s`` seconds, so a known token costs no database round trip and a
revocation takes effect in every worker within ``ttl_s``.
"""

import hashlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from service.exceptions import Forbidden, RateLimited, Unauthorized
from service.storage.keys import KeyInfo

SCOPES = ("read", "write", "admin")
_RANK = {name: rank for rank, name in enumerate(SCOPES)}

#: Paths anyone may call: liveness, the spec, the docs pages and the web page at / (and their
#: assets). The pages hold no data: what they show, they ask the API for with the user's key.
PUBLIC_PATHS = frozenset({"/health", "/openapi.json", "/docs", "/redoc", "/"})
PUBLIC_PREFIXES = ("/docs/", "/web/")
_READ_POSTS = ("/locate", "/plan", "/act", "/table", "/reachable")


def required_scope(method: str, path: str) -> str | None:
    """The scope a request needs (None: public). The same rule gives the spec's security."""
    if path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES):
        return None
    if method == "DELETE":
        return "admin"
    if method in ("GET", "HEAD", "OPTIONS") or path.endswith(_READ_POSTS):
        return "read"
    return "write"


def grants(scope: str, needed: str) -> bool:
    """Whether a key of ``scope`` may do what needs ``needed``."""
    return _RANK.get(scope, -1) >= _RANK[needed]


@dataclass
class _Bucket:
    tokens: float
    at: float


class RateLimiter:
    """A token bucket per key, in this process: ``rate`` requests per second on average,
    ``burst`` at once. ``rate`` 0 turns it off."""

    def __init__(self, rate: float, burst: int, clock: Callable[[], float] = time.monotonic):
        self.rate = rate
        self.burst = max(1, burst)
        self._clock = clock
        self._buckets: dict[int, _Bucket] = {}
        self._lock = threading.Lock()

    def take(self, key_id: int) -> None:
        """Spend one token of the key's bucket, or raise :class:`RateLimited`."""
        if self.rate <= 0:
            return
        now = self._clock()
        with self._lock:
            bucket = self._buckets.get(key_id)
            if bucket is None:
                bucket = self._buckets[key_id] = _Bucket(float(self.burst), now)
            bucket.tokens = min(self.burst, bucket.tokens + (now - bucket.at) * self.rate)
            bucket.at = now
            if bucket.tokens >= 1:
                bucket.tokens -= 1
                return
            wait = (1 - bucket.tokens) / self.rate
        raise RateLimited(
            f"more than {self.rate:g} requests per second with this key", math.ceil(wait)
        )


class Authenticator:
    """Decides each request: the key of its bearer token (cached per process), whether keys are
    required at all, and whether the key's scope suffices.

    ``lookup(token)`` and ``keys_exist()`` are the database calls (blocking); they run only on a
    cache miss: a token not seen in the last ``ttl_s`` seconds, or (while no key exists) at most
    once per ``ttl_s`` to learn whether one has been created.
    """

    _MAX_ENTRIES = 10_000

    def __init__(
        self,
        lookup: Callable[[str], KeyInfo | None],
        keys_exist: Callable[[], bool],
        ttl_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.lookup = lookup
        self.keys_exist = keys_exist
        self.ttl_s = ttl_s
        self._clock = clock
        self._verdicts: dict[bytes, tuple[KeyInfo | None, float]] = {}
        self._keys_exist = False
        self._keys_checked = -math.inf

    @staticmethod
    def digest(token: str) -> bytes:
        """The cache key of a token (the token itself is not kept)."""
        return hashlib.sha256(token.encode()).digest()

    def cached(self, digest: bytes) -> tuple[bool, KeyInfo | None]:
        """(hit, key) from the cache; a miss when absent or older than ``ttl_s``."""
        entry = self._verdicts.get(digest)
        if entry is None or entry[1] < self._clock():
            return False, None
        return True, entry[0]

    def remember(self, digest: bytes, key: KeyInfo | None) -> None:
        """Cache a verdict for ``ttl_s`` seconds."""
        if len(self._verdicts) >= self._MAX_ENTRIES:
            self._verdicts.clear()  # bounded: unknown tokens cannot grow it without limit
        self._verdicts[digest] = (key, self._clock() + self.ttl_s)
        if key is not None:
            self._keys_exist = True

    def keys_known_to_exist(self) -> bool | None:
        """True once a key was seen (keys are revoked, never deleted: it stays true); None when
        the answer is older than ``ttl_s`` and must be asked again."""
        if self._keys_exist:
            return True
        if self._clock() - self._keys_checked > self.ttl_s:
            return None
        return False

    def learn_keys_exist(self, exist: bool) -> None:
        """Record the database's answer to "does any key exist"."""
        self._keys_exist = self._keys_exist or exist
        self._keys_checked = self._clock()

    @staticmethod
    def check_scope(key: KeyInfo | None, needed: str, has_token: bool) -> None:
        """Raise unless ``key`` grants ``needed``."""
        if key is None:
            if has_token:
                raise Unauthorized("the API key is not valid (unknown or revoked)", invalid=True)
            raise Unauthorized("an API key is required: send Authorization: Bearer <token>")
        if not grants(key.scope, needed):
            raise Forbidden(
                f"this key's scope is {key.scope!r}; this call needs {needed!r}",
                scope=key.scope,
                required_scope=needed,
            )
