"""Pictures: PyVista off-screen scenes (``scene``), what a picture of a result needs
(``takeview``), PNG strips and movies (``render``) and the HTML report (``report``).
The names of 0.3's ``jaxface.viz`` module are re-exported here."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["scene", "takeview", "render", "report"],
    {**dict.fromkeys(["VIEWS", "MARKER_COLOR", "POINT_COLOR", "SEGMENT_COLOR", "DEBIAN_GL",
                      "RenderUnavailableError", "ensure_offscreen", "camera_for",
                      "FrameRenderer", "render_frame"], "scene"),
     "render_result": "render", "heatmap": "render"})
