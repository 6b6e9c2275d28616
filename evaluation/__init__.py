"""Evaluation of the Skin Shading add-on: benchmarks, ground truth, studies, the demo, mesh generators.

Not part of the product: ``tools/build.py`` ships ``skin_shading/`` (plus ``node_groups/`` and ``luts/``)
and refuses a zip holding any module of this package.  It lives beside ``skin_shading/`` in the
repository and is run from a clone:

- benchmarks: ``bench_lut``, ``bench_core`` (curvature, thickness), ``bench_bake``, ``bench_render``,
  ``bench_material``, ``bench_lights``, ``bench_shading`` (``python -m skin_shading bench ...`` forwards
  here);
- ground truth and references: ``groundtruth``, ``texture_truth``, ``texture_truth_head``,
  ``references``, ``accuracy``, ``cycles_calibration``;
- studies and reports: ``curvature_study``, ``transmission_study``, ``report``;
- the demo: ``demo``, ``demo_pipeline`` (``python -m skin_shading demo``);
- mesh generators: ``meshgen``.

Direction of the imports: this package imports ``skin_shading`` (absolute imports, e.g.
``from skin_shading.core import lut as lut_core``); nothing under ``skin_shading/`` imports it.
Modules with a ``main`` run as ``python -m evaluation.<module>`` from the repository root.
"""
