"""Figures (matplotlib lives only here) and Rerun views (``rerun_view``; rerun-sdk only there,
the mapping of a run to entities apart in ``view_frames``)."""
