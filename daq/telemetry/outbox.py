"""What waits to be published: a bounded queue, and the latest message of each retained topic.

`put` never blocks and never fails: a full queue drops its oldest message and counts it
(`dropped`, and `take_dropped` for the part not yet reported). A retained message (the run's
state, the final result) is not queued: the latest one of its topic replaces the previous one and
is marked to be sent, and every retained message is marked again when a connection is made (a
restarted broker without persistence has forgotten them), so the state is never among the
dropped; an empty retained message (which deletes the broker's) is sent once. Messages leave in
the order they were put (`next`), and only once they were sent (`sent`): one that failed is sent
again on the next connection (at least once). The message on its way (`inflight`) is not the
one a full queue drops.

Not thread-safe, not loop-bound: the event loop's code alone uses it, across the two event loops
of a `daq run` (the campaign's, then the one that publishes the result).
"""

from __future__ import annotations

import collections
import dataclasses
import itertools


@dataclasses.dataclass(frozen=True)
class Message:
    seq: int
    topic: str
    payload: bytes
    retain: bool


class Outbox:
    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError("an outbox holds at least one message")
        self.size = size
        self._queue: collections.deque[Message] = collections.deque()
        self._retained: dict[str, Message] = {}
        self._due: set[str] = set()  # retained topics to send
        self._seq = itertools.count()
        self.dropped = 0
        self._reported = 0
        self.published = 0
        self.inflight: Message | None = None  # being published (set by the link)

    def put(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        m = Message(next(self._seq), topic, payload, retain)
        if retain:
            self._retained[topic] = m
            self._due.add(topic)
            return
        if len(self._queue) >= self.size:
            self.dropped += 1
            # the oldest goes, unless it is on its way: then the next oldest (or this one)
            victim = 1 if self._queue[0] is self.inflight else 0
            if victim >= len(self._queue):
                return
            del self._queue[victim]
        self._queue.append(m)

    def connected(self) -> None:
        """A connection was made: every retained message is due again."""
        self._due = set(self._retained)

    def next(self) -> Message | None:
        """The oldest message to send (without removing it), or None."""
        due = [self._retained[t] for t in self._due]
        head = self._queue[0] if self._queue else None
        candidates = [m for m in (*due, head) if m is not None]
        return min(candidates, key=lambda m: m.seq) if candidates else None

    def sent(self, m: Message) -> None:
        """`m` (from `next`) was acknowledged by the broker."""
        self.published += 1
        if m.retain:
            if self._retained.get(m.topic) is m:
                self._due.discard(m.topic)
                if not m.payload:  # a deletion: once is enough
                    del self._retained[m.topic]
        elif self._queue and self._queue[0] is m:
            self._queue.popleft()

    def take_dropped(self) -> int:
        """Drops since the last call."""
        n, self._reported = self.dropped - self._reported, self.dropped
        return n

    def __len__(self) -> int:
        return len(self._queue) + len(self._due)
