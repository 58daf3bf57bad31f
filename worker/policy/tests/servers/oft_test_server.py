"""A test server following OpenVLA-OFT's `vla-scripts/deploy.py` contract: POST /act with a
json_numpy body, a JSON list of 8 raw actions back, the JSON string "error" (HTTP 200) on failure.
Standard library HTTP server, so the test needs no FastAPI.

usage: oft_test_server.py PORT DUMP_DIR MODE
MODE: ok | nan | shape | error | slow | die_after:N | infer_ms:X
"""
import json, os, sys, time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
import numpy as np
import json_numpy

port, dump, mode = int(sys.argv[1]), sys.argv[2], sys.argv[3]
GRIPPER = [1.0, 0.0, 0.7, 0.2, 0.5, 0.99, 0.01, 0.6]


def expected(k):
    a = np.zeros((8, 7))
    for i in range(8):
        for j in range(6):
            a[i, j] = ((k * 8 + i) * 7 + j) % 11 / 11.0 - 0.5
        a[i, 6] = GRIPPER[i]
    return a


class Handler(BaseHTTPRequestHandler):
    calls = 0

    def log_message(self, *args):
        pass

    def do_POST(self):
        if self.path != "/act":
            self.send_error(404)
            return
        k = Handler.calls
        Handler.calls += 1
        body = self.rfile.read(int(self.headers["Content-Length"]))
        obs = json_numpy.loads(body)
        meta = {key: [str(v.dtype), list(v.shape)] if isinstance(v, np.ndarray) else [type(v).__name__, v] for key, v in obs.items()}
        json.dump(meta, open(f"{dump}/req_{k}.json", "w"))
        np.savez(f"{dump}/req_{k}.npz", **{key: v for key, v in obs.items() if isinstance(v, np.ndarray)})
        if mode.startswith("die_after:") and k >= int(mode.split(":")[1]):
            os._exit(1)
        t0 = time.monotonic()
        if mode == "slow":
            time.sleep(5)
        if mode.startswith("infer_ms:"):
            time.sleep(float(mode.split(":")[1]) / 1000)
        actions = expected(k)
        if mode == "nan":
            actions[5, 0] = np.nan
        reply = [actions[i] for i in range(8)]
        if mode == "shape":
            reply = reply[:7]
        out = json.dumps("error") if mode == "error" else json_numpy.dumps(reply)
        infer_ms = (time.monotonic() - t0) * 1000
        data = out.encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.send_header("X-Infer-Ms", f"{infer_ms:.3f}")
        self.end_headers()
        self.wfile.write(data)


ThreadingHTTPServer(("127.0.0.1", port), Handler).serve_forever()
