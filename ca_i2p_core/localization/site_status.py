"""What /diagnostics says of a site map (map_path:=SITE): its keyframes, which of them the last frame
matched, and how many PnP inliers came from each correspondence source."""

from __future__ import annotations


def site_diagnostics(outcome, keyframes) -> dict[str, str]:
    """Diagnostics key-values for the last ``outcome`` (a tracker Outcome or None) against a site's
    ``keyframes`` (a KeyframeSet; None: the map has no keyframes, nothing to say)."""
    if keyframes is None:
        return {}
    values = {"site_keyframes": str(len(keyframes))}
    if outcome is not None:
        values["keyframes_used"] = ",".join(outcome.keyframes)
        for source, count in sorted(outcome.inliers_by_source.items()):
            values[f"inliers_{source}"] = str(count)
    return values
