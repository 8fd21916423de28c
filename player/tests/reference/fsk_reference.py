#!/usr/bin/env python3
"""A .fsk decoder written from format-spec.md alone, sharing no code with flatskin: the
independent implementation the conformance vectors are checked against.

    fsk_reference.py FILE.fsk OUT.f32

writes the decoded frames (P x N x 3 little-endian float32, frame-major) to OUT.f32 and prints
one JSON line: {"frames": decoded, "error": null or the message}. Exit status 0 either way
(an error is a result to compare, not a failure of the script).

Needs numpy (float32 arithmetic: every ufunc rounds on its own, none fuses) and zstandard.
"""

import json
import struct
import sys
import zlib

import numpy as np
import zstandard

F32 = np.float32
MAX_Q = 1 << 24


class Bad(Exception):
    """The file breaks a rule of the spec."""


class Cut(Exception):
    """The bytes stop early."""


def decompress(data, expected):
    """Section 3.2: exactly one zstd frame, running to the end, of `expected` bytes."""
    try:
        params = zstandard.get_frame_parameters(data)
        if params.dict_id != 0:
            raise Bad("the zstd frame names dictionary %d" % params.dict_id)
        if params.content_size not in (zstandard.CONTENTSIZE_UNKNOWN, expected):
            raise Bad("zstd content size %d, expected %d" % (params.content_size, expected))
        obj = zstandard.ZstdDecompressor().decompressobj()
        out = obj.decompress(data)
    except zstandard.ZstdError as e:
        raise Bad("zstd: %s" % e)
    if not obj.eof:
        raise Bad("zstd frame incomplete")
    if obj.unused_data:
        raise Bad("bytes after the zstd frame")
    if len(out) != expected:
        raise Bad("decompressed %d bytes, expected %d" % (len(out), expected))
    return out


class Ints:
    """Section 4.1: LEB128 varints, shortest form, < 2^32; zigzag for signed values."""

    def __init__(self, raw, at=0):
        self.raw, self.at = raw, at

    def u(self):
        v = 0
        for k in range(5):
            if self.at >= len(self.raw):
                raise Bad("integer stream ends early")
            b = self.raw[self.at]
            self.at += 1
            v |= (b & 0x7F) << (7 * k)
            if b & 0x80 == 0:
                if k > 0 and b == 0:
                    raise Bad("varint not in its shortest form")
                if v >= 1 << 32:
                    raise Bad("varint beyond 32 bits")
                return v
        raise Bad("varint longer than 5 bytes")

    def s(self):
        u = self.u()
        return (u >> 1) ^ -(u & 1)

    def done(self):
        return self.at == len(self.raw)


def stream(payload, at, bound):
    """An integer stream: u32 length L (at most `bound`), then L compressed bytes."""
    if len(payload) < at + 4:
        raise Bad("payload too short")
    (length,) = struct.unpack_from("<I", payload, at)
    if length > bound:
        raise Bad("integer stream of %d bytes, bound %d" % (length, bound))
    return decompress(payload[at + 4:], length)


def floats(raw):
    v = np.frombuffer(raw, dtype="<f4").astype(F32)
    if not np.all(np.isfinite(v)):
        raise Bad("non-finite float")
    return v


def read_rest(payload, coding, n):
    if coding == 0:
        return floats(decompress(payload, 12 * n)).reshape(n, 3)
    if len(payload) < 16:
        raise Bad("REST too short")
    head = floats(payload[:16])
    origin, step = head[:3], head[3]
    if not step > 0:
        raise Bad("grid step not positive")
    r = Ints(stream(payload, 16, 15 * n))
    q = np.zeros((n, 3), dtype=np.int64)
    prev = [0, 0, 0]
    for i in range(n):
        for a in range(3):
            prev[a] += r.s()
            if abs(prev[a]) > MAX_Q:
                raise Bad("grid coordinate beyond 2^24")
            q[i, a] = prev[a]
    if not r.done():
        raise Bad("bytes after the last vertex")
    # Section 6: r = o + (s * q), each operation rounded to f32.
    return origin[None, :] + step * q.astype(F32)


def read_weights(payload, coding, n, h):
    """Returns a list, per vertex, of (handle, weight as f32), in increasing handle order."""
    if coding == 0:
        w = floats(decompress(payload, 4 * n * h)).reshape(n, h)
        return [[(j, w[i, j]) for j in range(h)] for i in range(n)]
    if len(payload) < 2:
        raise Bad("WGHT too short")
    b, k = payload[0], payload[1]
    if not 1 <= b <= (16 if coding == 1 else 24):
        raise Bad("weight precision %d bits in weight coding %d" % (b, coding))
    if not 1 <= k <= min(h, 255):
        raise Bad("K = %d" % k)
    raw = stream(payload, 2, 6 * n + 10 * n * k)
    if len(raw) < n:
        raise Bad("counts cut short")
    counts = list(raw[:n])
    if any(c < 1 or c > k for c in counts) or max(counts) != k:
        raise Bad("a count outside 1..=K, or K not the largest")
    r = Ints(raw, n)
    handles = []
    for c in counts:
        hs = []
        for s in range(c):
            v = r.u()
            j = v if s == 0 else hs[-1] + 1 + v
            if j >= h:
                raise Bad("handle beyond h")
            hs.append(j)
        handles.append(hs)
    parents = [0] * n
    for i in range(1, n):
        back = r.u()
        if back > i - 1:
            raise Bad("parent not earlier")
        parents[i] = i - 1 - back
    one = 1 << b
    q = []
    for i in range(n):
        pred = dict(zip(handles[parents[i]], q[parents[i]])) if i > 0 else {}
        qi, total = [], 0
        for j in handles[i][:-1]:
            v = pred[j] + r.s() if j in pred else r.u() + 1
            if not 1 <= v < one:
                raise Bad("weight outside 1..2^b-1")
            qi.append(v)
            total += v
        if one - total < 1:
            raise Bad("weights exceed one")
        qi.append(one - total)
        q.append(qi)
    if not r.done():
        raise Bad("bytes after the last weight")
    unit = F32(1.0) / F32(one)
    return [[(j, F32(v) * unit) for j, v in zip(handles[i], q[i])] for i in range(n)]


def read_triangles(payload, kind, t, n):
    if kind == b"topo":
        idx = np.frombuffer(decompress(payload, 12 * t), dtype="<u4")
        if np.any(idx >= n):
            raise Bad("triangle index out of range")
        return idx.reshape(t, 3)
    r = Ints(stream(payload, 0, 15 * t))
    out, prev = [], 0
    for _ in range(t):
        a = prev + r.s()
        b, c = a + r.s(), a + r.s()
        if min(a, b, c) < 0 or max(a, b, c) >= n:
            raise Bad("triangle index out of range")
        out.append((a, b, c))
        prev = a
    if not r.done():
        raise Bad("bytes after the last triangle")
    return out


def read_group(payload, coding, h, count):
    if coding == 0:
        return floats(decompress(payload[8:], 48 * h * count)).reshape(count, h, 12)
    if len(payload) < 17:
        raise Bad("GRUP too short")
    steps = floats(payload[8:16])
    if not (steps[0] > 0 and steps[1] > 0):
        raise Bad("matrix step not positive")
    order = payload[16]
    if order > 2:
        raise Bad("prediction order %d" % order)
    r = Ints(stream(payload, 17, 60 * h * count))
    q = np.zeros((count, h, 12), dtype=np.int64)
    for f in range(count):
        for j in range(h):
            for e in range(12):
                o = min(order, f)
                pred = 0 if o == 0 else (q[f - 1, j, e] if o == 1 else 2 * q[f - 1, j, e] - q[f - 2, j, e])
                v = int(pred) + r.s()
                if abs(v) > MAX_Q:
                    raise Bad("matrix element beyond 2^24")
                q[f, j, e] = v
    if not r.done():
        raise Bad("bytes after the last matrix")
    scale = np.array([steps[1] if e % 4 == 3 else steps[0] for e in range(12)], dtype=F32)
    return q.astype(F32) * scale


def traversal(triangles, n, segments=1):
    """Sections 4.2 and 4.2.1: the breadth-first order in `segments` segments, each vertex's
    earlier neighbours D(v) within its segment, and the segments' bounds in the order."""
    nb = [set() for _ in range(n)]
    for tri in (triangles if triangles is not None else []):
        a, b, c = (int(x) for x in tri)
        for u, v in ((a, b), (b, c), (c, a)):
            if u != v:
                nb[u].add(v)
                nb[v].add(u)
    nb = [sorted(x) for x in nb]
    FREE, QUEUED, ORDERED = 0, 1, 2
    state = [FREE] * n
    order, bounds = [], [0]
    for j in range(segments):
        end = (j + 1) * n // segments
        queue, head = [], 0
        while len(order) < end:
            if head == len(queue):
                seed = state.index(FREE)
                state[seed] = QUEUED
                queue.append(seed)
            v = queue[head]
            head += 1
            state[v] = ORDERED
            order.append(v)
            for u in nb[v]:
                if state[u] == FREE:
                    state[u] = QUEUED
                    queue.append(u)
        for v in queue[head:]:
            state[v] = FREE
        bounds.append(len(order))
    place = [0] * n
    segment = [0] * n
    for j in range(segments):
        for k in range(bounds[j], bounds[j + 1]):
            place[order[k]] = k
            segment[order[k]] = j
    earlier = [[u for u in nb[v] if place[u] < place[v] and segment[u] == segment[v]]
               for v in order]
    return order, earlier, bounds


class Range:
    """Section 4.2's range decoder (the LZMA arithmetic), with adaptive probabilities."""

    def __init__(self, data):
        if len(data) < 1 or data[0] != 0:
            raise Bad("the range-coded stream must start with a 0 byte")
        self.data, self.at, self.over = data, 1, 0
        self.range, self.code = 0xFFFFFFFF, 0
        for _ in range(4):
            self.code = ((self.code << 8) | self.byte()) & 0xFFFFFFFF

    def byte(self):
        if self.at < len(self.data):
            self.at += 1
            return self.data[self.at - 1]
        self.over += 1
        return 0

    def norm(self):
        while self.range < 1 << 24:
            self.range = (self.range << 8) & 0xFFFFFFFF
            self.code = ((self.code << 8) | self.byte()) & 0xFFFFFFFF

    def bit(self, probs, i):
        p = probs[i]
        bound = (self.range >> 11) * p
        if self.code < bound:
            self.range = bound
            probs[i] = p + ((2048 - p) >> 5)
            b = 0
        else:
            self.code -= bound
            self.range -= bound
            probs[i] = p - (p >> 5)
            b = 1
        self.norm()
        return b

    def direct(self):
        self.range >>= 1
        b = 0
        if self.code >= self.range:
            self.code -= self.range
            b = 1
        self.norm()
        return b


class Residuals:
    """The residual binarisation of section 4.2, probabilities reset per PGRP."""

    def __init__(self, rc):
        self.rc = rc
        self.z = [1024] * 45
        self.g = [1024] * 27
        self.len = [[1024] * 32 for _ in range(45)]
        self.high = [[[1024] * 4 for _ in range(32)] for _ in range(45)]

    def read(self, m, g):
        rc = self.rc
        if rc.bit(self.z, m) == 0:
            return 0
        negative = rc.bit(self.g, g)
        c = 0
        while c < 31 and rc.bit(self.len[m], c) == 1:
            c += 1
        mag, t = 1, 1
        for _ in range(min(c, 2)):
            b = rc.bit(self.high[m][c], t)
            mag, t = 2 * mag + b, 2 * t + b
        for _ in range(c - min(c, 2)):
            mag = 2 * mag + rc.direct()
        return wrap32(-mag if negative else mag)


class Rans:
    """Section 4.2.1's rANS decoder of one segment, and its raw bits."""

    def __init__(self, data, raw):
        if len(data) < 12 or len(data) % 2:
            raise Bad("a rANS stream of %d bytes" % len(data))
        self.x = list(struct.unpack_from("<3I", data, 0))
        if min(self.x) < 1 << 16:
            raise Bad("a rANS state below 2^16")
        self.data, self.at = data, 12
        self.raw, self.bit = raw, 0

    def token(self, table, lane):
        if table is None:
            raise Bad("a residual from an empty table")
        freq, cum = table
        x = self.x[lane]
        s = x % 4096
        i = max(k for k in range(len(freq)) if cum[k] <= s and freq[k] > 0)
        x = freq[i] * (x // 4096) + s - cum[i]
        if x < 1 << 16:
            if self.at + 2 > len(self.data):
                raise Bad("the rANS stream ends early")
            (w,) = struct.unpack_from("<H", self.data, self.at)
            self.at += 2
            x = x * 65536 + w
        self.x[lane] = x
        return i

    def bits(self, m):
        v = 0
        for b in range(m):
            if self.bit >= 8 * len(self.raw):
                raise Bad("the raw bits end early")
            v |= ((self.raw[self.bit >> 3] >> (self.bit & 7)) & 1) << b
            self.bit += 1
        return v

    def finish(self):
        if self.at != len(self.data) or self.x != [1 << 16] * 3:
            raise Bad("a rANS stream does not end where its last token does")
        left = 8 * len(self.raw) - self.bit
        if left >= 8 or any((self.raw[self.bit >> 3] >> (b & 7)) & 1 for b in range(self.bit, 8 * len(self.raw))):
            raise Bad("raw bits after the last token")

    def residual(self, table, flip, lane):
        t = self.token(table, lane)
        if t == 0:
            x = 0
        else:
            big = (t + 1) // 2
            if big < 8:
                mag = big
            else:
                e = 3 + (big - 8) // 2
                mag = (1 << e) + ((big - 8) % 2) * (1 << (e - 1)) + self.bits(e - 1)
            x = wrap32(-mag if t % 2 == 0 else mag)
        return wrap32(-x) if flip else x


def read_tables(payload, at, count=90):
    """Section 4.2.1's `count` frequency tables from `at` (90; 360 in section 4.2.2): a list
    of (freq, cum) or None."""
    tables = []
    for m in range(count):
        t = payload[at]
        at += 1
        if t == 0:
            tables.append(None)
            continue
        if t > 131:
            raise Bad("table %d of %d tokens" % (m, t))
        b = payload[at]
        at += 1
        if not 1 <= b <= 12:
            raise Bad("table %d of precision %d" % (m, b))
        r = Ints(payload, at)
        f = [r.u() for _ in range(t)]
        at = r.at
        if max(f) > 1 << b or sum(f) != 1 << b:
            raise Bad("table %d's frequencies do not sum to 2^%d" % (m, b))
        freq = [x << (12 - b) for x in f]
        cum = [sum(freq[:k]) for k in range(t)]
        tables.append((freq, cum))
    return tables, at


def wrap32(x):
    """x reduced modulo 2^32 into [-2^31, 2^31 - 1]."""
    return ((x + (1 << 31)) % (1 << 32)) - (1 << 31)


def key(x):
    """Position coding 2: the order-preserving integer of an f32's bits (NaN: 0)."""
    if np.isnan(x):
        return 0
    b = int(np.array([x], dtype="<f4").view("<u4")[0])
    return b if b < 1 << 31 else -(b & 0x7FFFFFFF) - 1


def unkey(q):
    """The f32 of a key."""
    b = q if q >= 0 else ((-q - 1) | 0x80000000)
    return np.array([b], dtype="<u4").view("<f4")[0]


def sgn(x):
    return (x > 0) - (x < 0)


def rdiv(x, k):
    return (2 * x + k) // (2 * k)


def on_grid(x, origin, step):
    """R: a rig position brought to the grid in f32, rounded half even, clamped, NaN -> 0."""
    with np.errstate(invalid="ignore", over="ignore"):
        g = (x - origin[None, :]) / step
    r = np.rint(g.astype(np.float64))
    r = np.where(np.isnan(r), 0.0, np.clip(r, -MAX_Q, MAX_Q))
    return r.astype(np.int64)


def read_positions(payload, first, count, order, earlier, rig, coding, bounds=None):
    """A PGRP: returns the group's frames as f32 positions (count x N x 3). `rig(k)` skins the
    group's frame k. Codings 3 and 4 (section 4.2.1) need the segments' `bounds`."""
    if len(payload) < 24 + 2 * count:
        raise Bad("PGRP too short")
    f0, c0 = struct.unpack_from("<II", payload, 0)
    if f0 != first or c0 != count:
        raise Bad("PGRP of frames %d+%d, but its GRUP holds %d+%d" % (f0, c0, first, count))
    head = np.frombuffer(payload[8:24], dtype="<f4").astype(F32)
    if not np.all(np.isfinite(head)) or not head[3] > 0:
        raise Bad("grid origin or step not finite, or step not positive")
    origin, step = head[:3], head[3]
    floats32 = coding in (2, 4, 6)
    if floats32 and list(head) != [0, 0, 0, 1]:
        raise Bad("position coding %d needs grid origin 0, 0, 0 and step 1" % coding)
    anchors = []
    for k in range(count):
        mode, d = payload[24 + 2 * k], payload[25 + 2 * k]
        ok = ((mode == 0 and d == 0) or (mode == 1 and 1 <= d <= k) or (mode == 2 and d == 0 and k >= 2)
              or (mode == 3 and d == 0) or (mode == 4 and d == 0 and k >= 1))
        if not ok:
            raise Bad("anchor (%d, %d) not valid at frame %d of its group" % (mode, d, k))
        anchors.append((mode, d))
    n = len(order)
    q = np.zeros((count, n, 3), dtype=np.int64)
    rig_q = {}

    def rig_frame(k):
        if k not in rig_q:
            x = rig(k)
            if floats32:
                rig_q[k] = np.array([[key(v) for v in row] for row in x], dtype=np.int64)
            else:
                rig_q[k] = on_grid(x, origin, step)
        return rig_q[k]

    segmented = coding in (3, 4, 5, 6)
    fixed = coding in (5, 6)  # section 4.2.2
    if fixed:
        earlier = [dv[:4] for dv in earlier]
    if segmented:
        tables, at = read_tables(payload, 24 + 2 * count, 360 if fixed else 90)
        segs = len(bounds) - 1
        if at + 8 * segs > len(payload):
            raise Bad("the stream lengths end early")
        lengths = [struct.unpack_from("<II", payload, at + 8 * j) for j in range(segs)]
        at += 8 * segs
        coders = []
        for a_len, b_len in lengths:
            if at + a_len + b_len > len(payload):
                raise Bad("a segment's streams run past the payload")
            coders.append(Rans(payload[at:at + a_len], payload[at + a_len:at + a_len + b_len]))
            at += a_len + b_len
        if at != len(payload):
            raise Bad("bytes after the last segment's streams")
        seg_of = [j for j in range(segs) for _ in range(bounds[j], bounds[j + 1])]
    else:
        rc = Range(payload[24 + 2 * count:])
        res = Residuals(rc)

    before = [[0, 0, 0] for _ in range(n)]  # residuals of the frame before, per vertex
    for k, (mode, d) in enumerate(anchors):
        if mode == 0:
            a = np.zeros((n, 3), dtype=np.int64)
        elif mode == 1:
            a = q[k - d]
        elif mode == 2:
            a = 2 * q[k - 1] - q[k - 2]
        elif mode == 3:
            a = rig_frame(k)
        else:
            a = q[k - 1] + rig_frame(k) - rig_frame(k - 1)
        a = np.clip(a, -(1 << 31), (1 << 31) - 1).tolist()
        # Section 4.2.1's anchor class.
        klass = (1 if d == 1 else 3) if mode == 1 else {0: 0, 2: 2, 3: 4, 4: 5}[mode]
        qk = [[0, 0, 0] for _ in range(n)]
        e = [[0, 0, 0] for _ in range(n)]
        for rank, (v, dv) in enumerate(zip(order, earlier)):
            kv = len(dv)
            for axis in range(3):
                if kv == 0:
                    pred, s_abs, nsg = a[v][axis], 0, 0
                elif fixed:
                    moved = sum(wrap32(qk[u][axis] - a[u][axis]) for u in dv)
                    es = sum(e[u][axis] for u in dv)
                    w = (0, 65536, 32768, 21845, 16384)[kv]
                    pred = wrap32(a[v][axis] + ((2 * moved + es) * w + (1 << 16)) // (1 << 17))
                    s_abs = sum(abs(e[u][axis]) for u in dv)
                    nsg = sum(sgn(e[u][axis]) for u in dv)
                else:
                    moved = sum(qk[u][axis] - a[u][axis] for u in dv)
                    es = sum(e[u][axis] for u in dv)
                    pred = a[v][axis] + rdiv(moved, kv) + rdiv(es, 2 * kv)
                    s_abs = sum(abs(e[u][axis]) for u in dv)
                    nsg = sum(sgn(e[u][axis]) for u in dv)
                if kv == 0 or s_abs == 0:
                    sigma = 0
                elif s_abs <= kv:
                    sigma = 1
                elif s_abs <= 3 * kv:
                    sigma = 2
                elif s_abs <= 8 * kv:
                    sigma = 3
                else:
                    sigma = 4
                prev = before[v][axis] if k > 0 else 0
                tau = 0 if prev == 0 else (1 if abs(prev) <= 2 else 2)
                if segmented:
                    flip = nsg < 0 or (nsg == 0 and prev < 0)
                    table = 15 * klass + 5 * tau + sigma + (90 * (4 * k // count) if fixed else 0)
                    r = coders[seg_of[rank]].residual(tables[table], flip, axis)
                else:
                    m = (5 * tau + sigma) * 3 + axis
                    g = (3 * (sgn(nsg) + 1) + sgn(prev) + 1) * 3 + axis
                    r = res.read(m, g)
                value = pred + r
                if fixed:
                    value = wrap32(value)
                    if not floats32 and abs(value) > MAX_Q:
                        raise Bad("grid point beyond 2^24 in frame %d" % (first + k))
                elif floats32:
                    value = wrap32(value)
                elif abs(value) > MAX_Q:
                    raise Bad("grid point beyond 2^24 in frame %d" % (first + k))
                qk[v][axis] = value
                e[v][axis] = r
        if not segmented and rc.over > 0:
            raise Bad("the range-coded stream ends inside frame %d" % (first + k))
        q[k] = np.array(qk, dtype=np.int64)
        before = e
    if segmented:
        for c in coders:
            c.finish()
    elif rc.at != len(rc.data):
        raise Bad("%d bytes after the last residual" % (len(rc.data) - rc.at))
    if floats32:
        x = np.array([[[unkey(int(c)) for c in v] for v in frame] for frame in q], dtype=F32)
    else:
        # Section 6: x = o + (s * q), each operation rounded to f32.
        with np.errstate(over="ignore"):
            x = origin[None, None, :] + step * q.astype(F32)
    if not np.all(np.isfinite(x)):
        raise Bad("a position o + s * q overflows f32")
    return x


def skin(rest, influences, matrices):
    """Section 6, vectorised over vertices (each element of a float32 array op is rounded on
    its own): B accumulates w * T in each vertex's handle order, then the rows are applied."""
    n = len(rest)
    k = max(len(inf) for inf in influences)
    idx = np.zeros((n, k), dtype=np.int64)
    wts = np.zeros((n, k), dtype=F32)
    for i, inf in enumerate(influences):
        for s, (j, w) in enumerate(inf):
            idx[i, s], wts[i, s] = j, w
    b = np.zeros((n, 12), dtype=F32)
    for s in range(k):
        # Slots past a vertex's count have weight 0: adding +-0 changes nothing.
        b = b + wts[:, s:s + 1] * matrices[idx[:, s]]
    x, y, z = rest[:, 0], rest[:, 1], rest[:, 2]
    out = np.empty((n, 3), dtype=F32)
    for row in range(3):
        out[:, row] = ((b[:, 4 * row] * x + b[:, 4 * row + 1] * y) + b[:, 4 * row + 2] * z) + b[:, 4 * row + 3]
    return out


def read_body(payload, bound):
    """A body (section 4.3): u32 raw length L <= bound, then one zstd frame of L bytes."""
    if len(payload) < 4:
        raise Bad("a body shorter than its length field")
    (length,) = struct.unpack_from("<I", payload, 0)
    if length > bound:
        raise Bad("a body of %d bytes, at most %d" % (length, bound))
    return decompress(payload[4:], length)


class Fields:
    """Reads a body's fields in order; running past its end or leaving bytes is an error."""

    def __init__(self, raw):
        self.raw, self.at = raw, 0

    def take(self, n):
        if self.at + n > len(self.raw):
            raise Bad("the body ends early")
        b = self.raw[self.at:self.at + n]
        self.at += n
        return b

    def u8(self):
        return self.take(1)[0]

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def f32s(self, n):
        v = np.frombuffer(self.take(4 * n), dtype="<f4")
        if not np.all(np.isfinite(v)):
            raise Bad("non-finite value")
        return v

    def name(self):
        return self.take(self.u8()).decode("utf-8")

    def done(self):
        if self.at != len(self.raw):
            raise Bad("%d bytes after the body's last field" % (len(self.raw) - self.at))


def read_tracks(payload, p):
    f = Fields(read_body(payload, 4 + 273 * p))
    count = f.u32()
    if not 1 <= count <= p:
        raise Bad("%d tracks for %d frames" % (count, p))
    tracks, nxt = [], 0
    for _ in range(count):
        name, first, frames, kind = f.name(), f.u32(), f.u32(), None
        kind = f.u8()
        if not 1 <= frames <= p:
            raise Bad("a track of %d frames" % frames)
        if kind == 0:
            fps, start = f.f32s(2)
            if not fps > 0:
                raise Bad("a track of %r frames per second" % fps)
        elif kind == 1:
            times = f.f32s(frames)
            if np.any(np.diff(times) <= 0):
                raise Bad("key times not increasing")
        else:
            raise Bad("track timing %d" % kind)
        if first != nxt or name in [t[0] for t in tracks]:
            raise Bad("tracks out of order or named twice")
        nxt = first + frames
        tracks.append([name, first, frames])
    if nxt != p:
        raise Bad("tracks cover %d frames of %d" % (nxt, p))
    f.done()
    return tracks


def read_parts(payload, t):
    f = Fields(read_body(payload, 8 + 4096 * 256 + 4 * t))
    m = f.u32()
    if not 1 <= m <= 4096:
        raise Bad("%d meshes" % m)
    names = [f.name() for _ in range(m)]
    materials = f.u32()
    if materials > 4096:
        raise Bad("%d materials" % materials)
    mesh = np.frombuffer(f.take(2 * t), dtype="<u2")
    material = np.frombuffer(f.take(2 * t), dtype="<u2")
    if np.any(mesh >= m) or np.any((material >= materials) & (material != 65535)):
        raise Bad("a face id out of range")
    f.done()
    return names


def read_attribute(payload, t, minor):
    f = Fields(read_body(payload, 262 + 60 * t))
    kind, w, name, count = f.u8(), f.u8(), f.name(), f.u32()
    if kind == 3 and minor < 5:
        raise Bad("attribute kind 3 (texture coordinates, V up) is 1.5, in a file marked 1.%d" % minor)
    if (kind, w) not in ((0, 2), (1, 3), (1, 4), (2, 3), (3, 2)) or count > 3 * t:
        raise Bad("attribute %r: kind %d, %d components, %d values" % (name, kind, w, count))
    f.f32s(count * w)
    corners = np.frombuffer(f.take(12 * t), dtype="<u4")
    if np.any(corners >= count):
        raise Bad("attribute %r: a corner index out of range" % name)
    f.done()
    return [kind, name, count]


SIGNATURES = {"image/png": b"\x89PNG\r\n\x1a\n", "image/jpeg": b"\xff\xd8\xff",
              "image/ktx2": b"\xabKTX 20\xbb\r\n\x1a\n"}


def read_image(payload):
    f = Fields(payload)
    f.name()
    mime, storage = f.name(), f.u8()
    rest = payload[f.at:]
    if storage == 0:
        webp = mime == "image/webp" and rest[:4] == b"RIFF" and rest[8:12] == b"WEBP"
        if not (webp or (mime in SIGNATURES and rest.startswith(SIGNATURES[mime]))):
            raise Bad("an image whose bytes are not its %r" % mime)
    elif storage != 1 or not 1 <= len(rest) <= 4096:
        raise Bad("image storage %d" % storage)
    return mime


ASSET = (b"trak", b"mesh", b"attr", b"matl", b"imag")


def decode(data, emit, asset=None):
    """Decodes `data`, calling emit(frame positions) per frame; raises Bad or Cut."""
    if len(data) < 12:
        raise Cut("the signature")
    if data[:8] != b"\x89FSK\r\n\x1a\n":
        raise Bad("not a flatskin file")
    major, minor = struct.unpack_from("<HH", data, 8)
    if major != 1:
        raise Bad("unsupported version %d.%d" % (major, minor))
    at = 12

    def chunk():
        nonlocal at
        if at + 8 > len(data):
            raise Cut("a chunk header at %d" % at)
        kind = data[at:at + 4]
        (length,) = struct.unpack_from("<I", data, at + 4)
        if not all(65 <= c <= 90 or 97 <= c <= 122 for c in kind):
            raise Bad("chunk type not four letters")
        if length > 1 << 30:
            raise Bad("chunk length")
        if at + 12 + length > len(data):
            raise Cut("chunk %s at %d" % (kind.decode(), at))
        payload = data[at + 8:at + 8 + length]
        (crc,) = struct.unpack_from("<I", data, at + 8 + length)
        if zlib.crc32(kind + payload) != crc:
            raise Bad("CRC mismatch in %s" % kind.decode())
        offset = at
        at += 12 + length
        return kind, offset, payload

    kind, _, head = chunk()
    if kind != b"HEAD" or len(head) < 36:
        raise Bad("the first chunk must be HEAD of at least 36 bytes")
    n, p, h, g, t = struct.unpack_from("<5I", head, 0)
    timing = struct.unpack_from("<3f", head, 20)
    cw, cm, cr = head[32], head[33], head[34]
    if not (1 <= n <= 1 << 26 and 1 <= p <= 1 << 24 and 1 <= h <= 4096 and n * h <= 1 << 28
            and 1 <= g <= 4096 and t <= 1 << 28):
        raise Bad("HEAD counts beyond the limits")
    if not all(np.isfinite(timing)):
        raise Bad("non-finite timing")
    if cw > 2 or max(cm, cr) > 1:
        raise Bad("unknown coding")
    if minor == 0 and max(cw, cm, cr) >= 1:
        raise Bad("coding 1 in a 1.0 file")
    if minor < 3 and cw == 2:
        raise Bad("weight coding 2 in a version 1.%d file" % minor)
    if minor >= 5 and head[35] > 1:
        raise Bad("up axis %d (0: Y, 1: Z)" % head[35])
    asset["z_up"] = minor >= 5 and head[35] == 1

    rest = weights = triangles = None
    layer = 0
    asset = {} if asset is None else asset
    while rest is None or weights is None:
        kind, _, payload = chunk()
        if kind in ASSET:
            if minor < 4:
                raise Bad("%s is a 1.4 chunk, in a file marked 1.%d" % (kind.decode(), minor))
            key = {b"trak": "tracks", b"mesh": "meshes", b"matl": "materials"}.get(kind)
            if key in asset:
                raise Bad("a second %s chunk" % kind.decode())
            if kind in (b"mesh", b"attr") and t == 0:
                raise Bad("%s without triangles" % kind.decode())
            if kind == b"trak":
                asset["tracks"] = read_tracks(payload, p)
            elif kind == b"mesh":
                asset["meshes"] = read_parts(payload, t)
            elif kind == b"attr":
                asset.setdefault("attributes", []).append(read_attribute(payload, t, minor))
            elif kind == b"matl":
                asset["materials"] = json.loads(read_body(payload, 1 << 24).decode("utf-8"))
            else:
                asset.setdefault("images", []).append(read_image(payload))
        elif kind in (b"tric", b"topo"):
            if t == 0 or triangles is not None or rest is not None or weights is not None:
                raise Bad("misplaced topology chunk")
            triangles = read_triangles(payload, kind, t, n)
        elif kind == b"PGRD":
            if minor < 2:
                raise Bad("a position layer in a file marked 1.%d" % minor)
            if layer or rest is not None or weights is not None or (t > 0 and triangles is None):
                raise Bad("PGRD out of place")
            if len(payload) == 1 and payload[0] in (1, 2):
                layer, segments = payload[0], 1
            elif payload[:1] in (b"\x03", b"\x04") and minor < 6:
                raise Bad("position coding %d in a version 1.%d file" % (payload[0], minor))
            elif payload[:1] in (b"\x05", b"\x06") and minor < 7:
                raise Bad("position coding %d in a version 1.%d file" % (payload[0], minor))
            elif len(payload) == 2 and payload[0] in (3, 4, 5, 6) and 1 <= payload[1] <= min(n, 64):
                layer, segments = payload[0], payload[1]
            else:
                raise Bad("unknown position coding %s (in a 1.%d file)" % (list(payload), minor))
        elif kind in (b"REST", b"WGHT"):
            if t > 0 and triangles is None:
                raise Bad("no topology chunk precedes %s" % kind.decode())
            if kind == b"REST":
                if rest is not None:
                    raise Bad("second REST")
                rest = read_rest(payload, cr, n)
            else:
                if weights is not None:
                    raise Bad("second WGHT")
                weights = read_weights(payload, cw, n, h)
        elif kind in (b"HEAD", b"GRUP", b"PGRP", b"indx", b"FEND") or kind[0] < 97:
            raise Bad("chunk %s out of place or unknown critical" % kind.decode())

    if layer:
        order, earlier, bounds = traversal(triangles, n, segments)
    groups, index_at, nxt = [], None, 0
    while True:
        kind, offset, payload = chunk()
        if kind == b"GRUP":
            if index_at is not None or len(payload) < 8:
                raise Bad("GRUP after the index, or too short")
            first, count = struct.unpack_from("<II", payload, 0)
            if first != nxt or not 1 <= count <= g or first + count > p:
                raise Bad("group range")
            for name, start, _ in asset.get("tracks", []):
                if first < start < first + count:
                    raise Bad("group of frames %d..%d crosses the start of track %r"
                              % (first, first + count, name))
            groups.append((first, offset))
            frames = read_group(payload, cm, h, count)
            if layer:
                kind2, _, payload2 = chunk()
                if kind2 != b"PGRP":
                    raise Bad("the GRUP at %d must be followed by its PGRP" % offset)
                xs = read_positions(payload2, first, count, order, earlier,
                                    lambda k: skin(rest, weights, frames[k]), layer, bounds)
                for f in range(count):
                    emit(xs[f])
            else:
                for f in range(count):
                    emit(skin(rest, weights, frames[f]))
            nxt = first + count
        elif kind == b"PGRP":
            raise Bad("PGRP in a file without PGRD, or not right after a GRUP")
        elif kind == b"indx":
            if index_at is not None:
                raise Bad("a second indx chunk")
            if nxt < p:
                raise Bad("misplaced indx")
            (cnt,) = struct.unpack_from("<I", payload, 0)
            if len(payload) != 4 + 12 * cnt:
                raise Bad("indx length")
            entries = [struct.unpack_from("<IQ", payload, 4 + 12 * e) for e in range(cnt)]
            if entries != groups:
                raise Bad("the index does not list the groups")
            index_at = offset
        elif kind == b"FEND":
            if nxt < p or len(payload) != 8:
                raise Bad("FEND before the last frame, or of the wrong size")
            (points,) = struct.unpack_from("<Q", payload, 0)
            if points != (index_at or 0):
                raise Bad("FEND's index offset is wrong")
            if at != len(data):
                raise Bad("%d bytes after FEND" % (len(data) - at))
            return
        elif kind in (b"HEAD", b"REST", b"WGHT", b"tric", b"topo", b"PGRD") + ASSET or kind[0] < 97:
            raise Bad("chunk %s out of place or unknown critical" % kind.decode())


def main():
    data = open(sys.argv[1], "rb").read()
    frames = []
    error = None
    asset = {}
    try:
        decode(data, frames.append, asset)
    except Cut as e:
        error = "truncated: " + str(e)
    except Bad as e:
        error = str(e)
    with open(sys.argv[2], "wb") as out:
        for f in frames:
            out.write(np.ascontiguousarray(f, dtype="<f4").tobytes())
    summary = {"tracks": asset.get("tracks", []), "meshes": asset.get("meshes", []),
               "attributes": asset.get("attributes", []),
               "materials": len(asset.get("materials", {}).get("materials", [])),
               "images": asset.get("images", [])}
    print(json.dumps({"frames": len(frames), "error": error, "asset": summary,
                      "z_up": asset.get("z_up", False)}))


if __name__ == "__main__":
    main()
