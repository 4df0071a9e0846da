"""What a lab's recording of the synthetic scene (estimators.synthetic) looks like on disk,
for the tests of recorded frames: the scenario that describes its microscope and gear,
and the clicks file."""
import csv

#: the synthetic scene's gear and optics, as a scenario file
LAB_SCENARIO = 'name = "lab"\n[gear]\nheight = 5.0\n'


def write_clicks(path, clicks):
    """A clicks file ``name,u,v`` of :class:`estimators.protocol.Clicks`."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "u", "v"])
        for n, (u, v) in zip(clicks.names, clicks.uv):
            w.writerow([n, f"{u:.3f}", f"{v:.3f}"])
