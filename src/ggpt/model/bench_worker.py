"""One measurement of ``ggpt bench network``, run as a fresh process: ``python -P bench_worker.py SPEC.json``.

The spec names the source tree to import ``ggpt`` from (this checkout's, or an export of an older
commit, so that the old implementation runs through its own code), the thread count, the model
config and a saved input. This file imports nothing from ``ggpt`` at module level and uses only
what every version has: ``GGPTNet(config)``, its call ``net(coords, is_guidance, link, has_link,
offsets)``, ``ggpt_loss``, and for ``refine`` mode ``refine_ggpt``.

Modes:
    train: net.train(); one warm-up step on 2,000 points, then step 1 on the input, whose peak RSS
        growth over the RSS just before it is the memory figure (``resource.getrusage`` high-water mark
        minus ``/proc/self/statm``), then ``repeats`` timed steps (forward, loss, backward).
    infer: net.eval() and ``torch.no_grad()``; the same, forward only.
    refine: ``refine_ggpt`` on a saved prior and X_s with an untrained net; time and peak RSS growth.
The result is one JSON object on the last line of stdout.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def _subset(inp: dict, n: int) -> dict:
    """The first ``n`` points of a one-chunk input, as a one-chunk input."""
    import torch

    out = {k: v[:n] for k, v in inp.items() if k != "offsets"}
    out["offsets"] = torch.tensor([n])
    return out


def _step(net, inp: dict, train: bool) -> None:
    import torch
    from ggpt.model.losses import ggpt_loss

    args = (inp["coords"], inp["is_guidance"], inp["link"], inp["has_link"], inp["offsets"])
    if not train:
        with torch.no_grad():
            net(*args)
        return
    x_hat, conf = net(*args)
    ggpt_loss(x_hat, conf, inp["target"], inp["valid"], inp["link"], inp["has_link"]).total.backward()
    net.zero_grad(set_to_none=True)


def _network(spec: dict) -> dict:
    import torch
    from ggpt.model.ggpt_net import GGPTNet

    torch.manual_seed(0)
    net = GGPTNet(spec["config"])
    train = spec["mode"] == "train"
    net.train(train)
    inp = torch.load(spec["input"])
    _step(net, _subset(inp, min(2000, inp["coords"].shape[0])), train)
    load = os.getloadavg()[0]
    rss0 = _rss_bytes()
    t = time.perf_counter()
    _step(net, inp, train)
    first = time.perf_counter() - t
    peak = _peak_bytes() - rss0
    times, cpu = [], []
    for _ in range(spec["repeats"]):
        t, c = time.perf_counter(), time.process_time()
        _step(net, inp, train)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return {"first_s": first, "times_s": times, "cpu_s": cpu, "peak_growth_bytes": peak, "rss_before_bytes": rss0,
            "load_before": load, "load_after": os.getloadavg()[0]}


def _refine(spec: dict) -> dict:
    import torch
    from ggpt.model.ggpt_net import GGPTNet
    from ggpt.refine.ggpt_refiner import GGPTRefineConfig, refine_ggpt

    torch.manual_seed(0)
    net = GGPTNet(spec["config"]).eval()
    data = torch.load(spec["input"], weights_only=False)
    load = os.getloadavg()[0]
    rss0 = _rss_bytes()
    t, c = time.perf_counter(), time.process_time()
    refine_ggpt(data["prior"], data["sfm"], net, GGPTRefineConfig(dense_stride=1))
    return {"times_s": [time.perf_counter() - t], "cpu_s": [time.process_time() - c],
            "peak_growth_bytes": _peak_bytes() - rss0, "rss_before_bytes": rss0, "load_before": load,
            "load_after": os.getloadavg()[0]}


def main(spec_path: str) -> None:
    with open(spec_path) as f:
        spec = json.load(f)
    sys.path.insert(0, spec["src"])
    import torch

    torch.set_num_threads(spec["threads"])
    result = _refine(spec) if spec["mode"] == "refine" else _network(spec)
    result["threads"] = torch.get_num_threads()
    print(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1])
