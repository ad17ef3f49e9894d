"""The live section's sender: a frames file's messages to UDP ports at a rate, one
datagram per message (``python sender.py FRAMES PORTS RATE_HZ DURATION_S``, ports
comma-separated). Standard library only, in its own interpreter, so that the CPU of the
bench's process is the aligner's. Frames file: records of kind (1 HIGHRES_IMU, 0 other),
uint16 length, frame; the IMU frames are paced at the rate, the others sent among them.
Prints one JSON line: sent per port, ports, wall s, the most an IMU frame was late (s)."""

import json, socket, struct, sys, time

if __name__ == "__main__":
    path, ports, rate, duration = sys.argv[1], [int(p) for p in sys.argv[2].split(",")], float(sys.argv[3]), float(sys.argv[4])
    blob = open(path, "rb").read()
    frames, i = [], 0
    while i < len(blob):
        kind, n = struct.unpack_from("<BH", blob, i)
        frames.append((kind == 1, blob[i + 3:i + 3 + n]))
        i += 3 + n
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    dests = [("127.0.0.1", p) for p in ports]
    period = 1.0 / rate
    sent = k = 0
    late = 0.0
    t0 = time.perf_counter() + 0.02
    for imu, buf in frames:
        if imu:
            if k * period >= duration:
                break
            due = t0 + k * period
            d = due - time.perf_counter()
            if d > 0:
                time.sleep(d)
            else:
                late = max(late, -d)
            k += 1
        for a in dests:
            try:
                s.sendto(buf, a)
            except OSError:
                pass
        sent += imu
    print(json.dumps({"sent_per_port": sent, "ports": len(ports), "wall_s": time.perf_counter() - t0, "max_late_s": late}))
