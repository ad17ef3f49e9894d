"""The least a Python reader pays for the live latency target: a fresh interpreter with
nothing but the standard library that waits (``poll``) for the datagrams and reads them
(mode "stamp": with the kernel's arrival stamp, as the link's reader does; "plain":
without; ``round_s`` > 0: what gathered, once a round) and does nothing else with them
(no decoding, no estimator). Its latency is the reader's alone; its CPU is the floor
under any service that hands each sample on within the target. It ends 0.2 s after the
sender stops, or at the deadline.

``python -S floor.py PORT DEADLINE_S MODE ROUND_S``: prints ``ready`` once bound, then one
JSON line (datagrams read, wall s, CPU %, latency p50 and p99 in ms). The code runs at
module level, as a ``-c`` program would, so that its cost is what it always measured."""

import json, resource, select, socket, struct, sys, time

if __name__ == "__main__":
    port, deadline_s, mode, round_s = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], float(sys.argv[4])
    stamp = mode == "stamp"
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
    if stamp:
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.0)
    ts = struct.Struct("@qq")
    buf = bytearray(2048)
    view = memoryview(buf)
    anc = socket.CMSG_SPACE(ts.size)
    p = select.poll()
    p.register(s.fileno(), select.POLLIN)
    print("ready", flush=True)
    lat, n, t_first, c_first, t_last, c_last = [], 0, None, None, None, None
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if round_s and n:
            time.sleep(round_s)  # rounds: what gathered meanwhile is read at once
        if not p.poll(100):
            if t_last is not None and time.monotonic() - t_last > 0.2:
                break  # the sender has stopped
            continue
        try:
            while True:
                if stamp:
                    k, ancdata, _, _ = s.recvmsg_into([view], anc)
                    now = time.monotonic()
                    off = now - time.time()
                    for level, kind, data in ancdata:
                        if kind == SO_TIMESTAMPNS and len(data) >= ts.size:
                            sec, nsec = ts.unpack_from(data)
                            lat.append(now - min(now, sec + nsec * 1e-9 + off))
                else:
                    s.recv_into(buf)
                    now = time.monotonic()
                n += 1
                if t_first is None:
                    r = resource.getrusage(resource.RUSAGE_SELF)
                    t_first, c_first = now, r.ru_utime + r.ru_stime
                t_last = now
        except BlockingIOError:
            pass
    r = resource.getrusage(resource.RUSAGE_SELF)
    c_last = r.ru_utime + r.ru_stime
    lat.sort()
    q = lambda f: 1e3 * lat[min(len(lat) - 1, int(f * len(lat)))] if lat else None
    wall = (t_last - t_first) if n > 1 else 0.0
    print(json.dumps({"read": n, "wall_s": wall, "cpu_percent": 100.0 * (c_last - c_first) / wall if wall > 0 else None,
                      "latency_ms_p50": q(0.5), "latency_ms_p99": q(0.99)}))
