#!/usr/bin/env python3
"""Render an `obscurance bench` bench.json as the Markdown tables of benches/README.md.

    python3 benches/tables.py benches/bench.json > /tmp/tables.md

Standard library only. Every figure comes from the one run in the file, so ratios are
same-run ratios.
"""
import json
import statistics
import sys


def fmt(x, nd=2):
    return f"{x:.{nd}f}"


def main(path):
    r = json.load(open(path))
    out = []
    p = out.append
    la, le = r.get("load_average_start"), r.get("load_average_end")
    p(
        f"Run: `obscurance bench` ({r['mode']} mode), {r['seconds']:.0f} s wall, {r['cpu']}, "
        f"{r['threads']} threads, Embree {r.get('embree_version') or 'absent'}, timings: "
        f"{r['timing']}; load average {la} at the start, {le} at the end."
    )
    p("")
    kernels = r["kernels"]
    scenes = list(dict.fromkeys(k["scene"] for k in kernels))
    threads = sorted({k["threads"] for k in kernels})

    def rows(scene, query, n):
        return [k for k in kernels if k["scene"] == scene and k["query"] == query and k["threads"] == n]

    def pick(rs, backend, width=None, robust=None, preset=None, api=None):
        for k in rs:
            if k["backend"] != backend:
                continue
            if api is not None and k.get("api", "packet") != api:
                continue
            if width is not None and k["width"] != width:
                continue
            if robust is not None and k["robust"] != robust:
                continue
            if preset is not None and k.get("preset") != preset:
                continue
            return k
        return None

    def best(rs, backend, robust=True, preset=None):
        c = [k for k in rs if k["backend"] == backend and k["robust"] == robust
             and (preset is None or k.get("preset") == preset)]
        return max(c, key=lambda k: k["mrays_per_s"]) if c else None

    p("#### Kernels (Mrays/s; same rays for every column)")
    p("")
    for q in ["closest", "occluded"]:
        for n in threads:
            p(f"**{q}, {n} thread{'s' if n > 1 else ''}**")
            p("")
            p("| scene | triangles | bvh w1 | bvh w64 | embree w1 | w4 | w8 | w16 | stream | non-robust stream | non-robust best | bvh / embree | bvh / non-robust | bvh / best |")
            p("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
            for s in scenes:
                rs = rows(s, q, n)
                if not rs:
                    continue
                b1 = pick(rs, "bvh", 1, preset="balanced")
                b64 = pick(rs, "bvh", 64, preset="balanced")
                e = [pick(rs, "embree", w, True) for w in (1, 4, 8, 16)]
                e += [pick(rs, "embree", robust=r, api="stream") for r in (True, False)]
                bb, eb, ef = best(rs, "bvh", preset="balanced"), best(rs, "embree"), best(rs, "embree", False)
                ebest = max([k for k in (eb, ef) if k], key=lambda k: k["mrays_per_s"], default=None)
                cell = lambda k: fmt(k["mrays_per_s"]) if k else "–"
                ratio = lambda a, b: f"{a['mrays_per_s'] / b['mrays_per_s']:.2f}×" if a and b else "–"
                call = lambda k: "stream" if k.get("api") == "stream" else f"w{k['width']}"
                efc = f"{ef['mrays_per_s']:.2f} ({call(ef)})" if ef else "–"
                p(f"| {s} | {rs[0]['triangles']} | {cell(b1)} | {cell(b64)} | "
                  + " | ".join(cell(k) for k in e)
                  + f" | {efc} | {ratio(bb, eb)} | {ratio(bb, ef)} | {ratio(bb, ebest)} |")
            p("")
    # Summary of ratios.
    p("**BVH / Embree** (best BVH width against the best robust / non-robust Embree call, any width or API; median over the scenes, range in brackets):")
    p("")
    p("| query | threads | bvh / embree (robust) | bvh / embree (non-robust) |")
    p("|---|---:|---:|---:|")
    for q in ["closest", "occluded"]:
        for n in threads:
            a, b = [], []
            for s in scenes:
                rs = rows(s, q, n)
                bb, eb, ef = best(rs, "bvh", preset="balanced"), best(rs, "embree"), best(rs, "embree", False)
                if bb and eb:
                    a.append(bb["mrays_per_s"] / eb["mrays_per_s"])
                if bb and ef:
                    b.append(bb["mrays_per_s"] / ef["mrays_per_s"])
            if a:
                sb = f"{statistics.median(b):.2f}× ({min(b):.2f}–{max(b):.2f})" if b else "–"
                p(f"| {q} | {n} | {statistics.median(a):.2f}× ({min(a):.2f}–{max(a):.2f}) | {sb} |")
    p("")
    # Presets' trace gain.
    p("#### BVH build presets: trace speed (batch, Mrays/s) and build")
    p("")
    p("| scene | query | threads | fast | balanced | quality | quality / balanced |")
    p("|---|---|---:|---:|---:|---:|---:|")
    for s in scenes:
        for q in ["closest", "occluded"]:
            for n in threads:
                rs = rows(s, q, n)
                f, b, qq = (pick(rs, "bvh", 64, preset=x) for x in ("fast", "balanced", "quality"))
                if f and b and qq:
                    p(f"| {s} | {q} | {n} | {fmt(f['mrays_per_s'])} | {fmt(b['mrays_per_s'])} | "
                      f"{fmt(qq['mrays_per_s'])} | {qq['mrays_per_s'] / b['mrays_per_s']:.2f}× |")
    p("")
    builds = r.get("builds", [])
    if builds:
        p(f"Builds (all {r['threads']} threads, best of the repetitions; seconds, and the ratio to Embree's default build):")
        p("")
        p("| scene | triangles | embree | bvh fast | bvh balanced (default) | bvh quality | bytes/triangle (fast / balanced / quality) |")
        p("|---|---:|---:|---:|---:|---:|---:|")
        for s in scenes:
            bs = {b["backend"] + ":" + b["preset"]: b for b in builds if b["scene"] == s}
            e = bs.get("embree:default")
            if not bs:
                continue

            def bc(key):
                b = bs.get(key)
                if not b:
                    return "–"
                if e:
                    return f"{b['build_seconds'] * 1e3:.1f} ms ({b['build_seconds'] / e['build_seconds']:.2f}×)"
                return f"{b['build_seconds'] * 1e3:.1f} ms"

            bpt = " / ".join(
                f"{bs[k]['bytes_per_triangle']:.1f}" for k in ("bvh:fast", "bvh:balanced", "bvh:quality") if k in bs
            )
            tri = next(iter(bs.values()))["triangles"]
            ec = f"{e['build_seconds'] * 1e3:.1f} ms" if e else "–"
            p(f"| {s} | {tri} | {ec} | {bc('bvh:fast')} | {bc('bvh:balanced')} | {bc('bvh:quality')} | {bpt} |")
        p("")
    ag = r.get("agreement", [])
    if ag:
        p("Agreement, ray by ray, of the default BVH with the default (robust) Embree on the kernel rays:")
        p("")
        p("| scene | query | rays | disagreements | agreement | max \\|Δt\\| / L_max |")
        p("|---|---|---:|---:|---:|---:|")
        for a in ag:
            p(f"| {a['scene']} | {a['query']} | {a['rays']} | {a['disagreements']} | "
              f"{100 * a['agreement']:.4f} % | {a['max_t_difference']:.1e} |")
        p("")
    pipe = r.get("pipeline", [])
    if pipe:
        p("#### Pipeline overhead")
        p("")
        p("| scene | backend | threads | rays | bake Mrays/s | kernel Mrays/s | bake / kernel |")
        p("|---|---|---:|---:|---:|---:|---:|")
        for x in pipe:
            p(f"| {x['scene']} | {x['backend']} | {x['threads']} | {x['rays']} | {fmt(x['bake_mrays_per_s'])} | "
              f"{fmt(x['kernel_mrays_per_s'])} | {fmt(x['efficiency'])} |")
        p("")
    conv = r.get("convergence", [])
    if conv:
        p("#### Convergence (default backend rows; all rows are in bench.json)")
        p("")
        default = pipe[0]["backend"] if pipe else conv[0]["backend"]
        p("| scene | backend | sampler | samples | seconds | rmse | max error |")
        p("|---|---|---|---:|---:|---:|---:|")
        for c in conv:
            if c["backend"] != default:
                continue
            name = c["sampler"] + (f" E={c['error_target']}" if c.get("error_target") else "")
            p(f"| {c['scene']} | {c['backend']} | {name} | {c['samples']:.0f} | {c['seconds']:.3f} | "
              f"{c['rmse']:.2e} | {c['max_error']:.2e} |")
        p("")
    rel = r.get("relight", [])
    if rel:
        p("#### Relight vs full bake")
        p("")
        p("| scene | patches | samples | bake s | relight s | ratio | shadow rays |")
        p("|---|---:|---:|---:|---:|---:|---:|")
        for x in rel:
            p(f"| {x['scene']} | {x['patches']} | {x['samples']} | {x['bake_seconds']:.2f} | "
              f"{x['relight_seconds']:.4f} | {x['ratio']:.0f}× | {x['shadow_rays']} |")
        p("")
    if r.get("notes"):
        p("Notes of the run: " + "; ".join(r["notes"]))
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "benches/bench.json")
