"""Pure-JAX batched renderer of MJX states to RGB + segmentation (docs/INTERFACES.md, render).

    renderer = render.make_renderer(mj_model, camera=0, height=64, width=64)
    out = renderer.render(data)   # {"rgb": uint8[H,W,3], "segmentation": int32[H,W]}
"""

from mjx_infopower.render.renderer import IMPLS, Renderer, camera_rays, make_renderer, pose, resolve_impl  # noqa: F401
