"""Markers partly hidden in one or two views: 3D error of forehead_left, robust against plain.

    .venv/bin/python -m tests.capture.cut_study [FOLDER] [none cut05 cut20 cut30 two20]

renders a 2 s session per case (data/synth.toml's rig, forehead_left cut by a dark straight
edge in cam1, or in cam0 and cam1, for the whole record), reconstructs it with the true rig
and prints forehead_left's RMS and worst error with capture.robust and with the plain
triangulation, and the view report. docs/capture.md gives the figures. (A tool, not a test.)
"""
import sys
import tempfile
from pathlib import Path

import numpy as np
from pipeline.synth_session import synthesize
from capture.markerset import load_marker_set
from capture.reconstruct import reconstruct_views, load_reconstruct_config, triangulate_labelled
root = Path(sys.argv[1]) if len(sys.argv) > 1 and not sys.argv[1] in ('none', 'cut05', 'cut20', 'cut30', 'two20') else Path(tempfile.mkdtemp())
BASE='''subject = "C"
seed = 5
[session]
duration_s = 2.0
[motion]
rest_s = 0.6
strokes = ["clench", "grind"]
period_s = 0.6
[render]
occlusions_per_camera = 0
transient_reflections = 0
[calibration]
frames = 2
'''
cases={'none':'', 'cut20':'[[render.cuts]]\nmarker = "forehead_left"\ncamera = "cam1"\nfraction = 0.2\nangle_deg = -60.0\n',
       'cut05':'[[render.cuts]]\nmarker = "forehead_left"\ncamera = "cam1"\nfraction = 0.05\nangle_deg = -60.0\n',
       'cut30':'[[render.cuts]]\nmarker = "forehead_left"\ncamera = "cam1"\nfraction = 0.3\nangle_deg = 30.0\n',
       'two20':'[[render.cuts]]\nmarker = "forehead_left"\ncamera = "cam1"\nfraction = 0.2\nangle_deg = -60.0\n[[render.cuts]]\nmarker = "forehead_left"\ncamera = "cam0"\nfraction = 0.2\nangle_deg = 200.0\n'}
which = [a for a in sys.argv[1:] if a in cases] or list(cases)
cfg=load_reconstruct_config()
for name in which:
    sub=root/f'{name}.toml'; sub.write_text(BASE+cases[name].replace('[[render.cuts]]','[[render.cuts]]'))
    out=root/name
    truth = synthesize(sub, out, overwrite=True)
    ms=load_marker_set(out/'markers.toml')
    from pipeline.session import load_session
    s=load_session(out)
    r=reconstruct_views(s.videos, truth.rig, s.marker_set)
    m=ms.names.index('forehead_left')
    plain=triangulate_labelled(truth.rig, r.pixels, cfg, ms.body_indices())
    for lab,pos in (('robust',r.trajectories.positions),('plain',plain.positions)):
        e=np.linalg.norm(pos-truth.markers.positions,axis=-1)*1e3
        print(name,lab,'forehead_left rms %.4f max %.4f mm; all rms %.4f'%(np.sqrt(np.nanmean(e[:,m]**2)),np.nanmax(e[:,m]),np.sqrt(np.nanmean(e**2))))
    print(name,'report',[l for l in r.view_report() if 'forehead_left' in l])
