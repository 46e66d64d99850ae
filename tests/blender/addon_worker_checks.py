"""The add-on scenario's checks of how workers fail and on how many threads they run (imported by addon_check.py,
which runs them in the same headless Blender)."""

from scenario_utils import refused, snapshot


def injected_failures(bpy, scan) -> dict:
    """A bug inside the core call (an exception nobody planned for) reaches the artist as one
    line, with the scene unchanged, for a worker operator (Fit to Scan) and a plain one (Add Body)."""
    import importlib

    out = {}
    for op, module, name, call in (
            ("fit_scan", "core.fitting.fit", "fit", lambda: bpy.ops.latenthuman.fit_scan()),
            ("add_body", "blender.bodies", "canonical_mesh", lambda: bpy.ops.latenthuman.add_body(source="MEAN"))):
        mod = importlib.import_module(f"bl_ext.user_default.latenthuman.{module}")
        original = getattr(mod, name)

        def broken(*args, **kwargs):
            raise IndexError("index -9223372036854775808 is out of bounds (injected)")

        setattr(mod, name, broken)
        bpy.context.view_layer.objects.active = scan
        before = snapshot(bpy)
        try:
            report = refused(call)
        finally:
            setattr(mod, name, original)
        out[op] = {"report": report, "unchanged": snapshot(bpy) == before}
    return out


def thread_checks(bpy) -> dict:
    """The add-on's workers run on the count the *CPU Threads* preference and core.threads' rule give:
    probed inside a real worker thread (operators.common.run_work, as Fit to Scan's invoke runs it)."""
    import importlib
    import threading

    import torch

    pkg = "bl_ext.user_default.latenthuman"
    common = importlib.import_module(f"{pkg}.operators.common")
    cache = importlib.import_module(f"{pkg}.blender.model_cache")
    prefs = importlib.import_module(f"{pkg}.blender.extension").get_preferences(bpy.context)
    before = torch.get_num_threads()
    out: dict = {"cores": importlib.import_module(f"{pkg}.core.threads").usable_cores()}
    for setting, ui in ((1, True), (0, True), (0, False)):
        prefs.cpu_threads = setting
        requested, reserve = cache.thread_request(bpy.context, ui=ui)
        box: dict = {}
        worker = threading.Thread(target=lambda r=requested, k=reserve, b=box: b.update(
            got=common.run_work(lambda progress: torch.get_num_threads(), None, r, k)))
        worker.start()
        worker.join()
        seen, th = box["got"]
        out[f"{setting}_{'ui' if ui else 'background'}"] = {"request": [requested, reserve], "seen": seen,
                                                           "chosen": th.threads, "how": th.choice.describe()}
    prefs.cpu_threads = 0
    out["main_thread_unchanged"] = torch.get_num_threads() == before
    return out
