#!/usr/bin/env python3
"""Turn the optiodom differential-drive recordings into odometry-calibration logs (chairpilot calibrate --logs).

Independent Python implementation (numpy + standard library); no code of the source repository
(MATLAB) is reused.  Input: the repository sousarbarb/optiodom, either a work tree (with data/diff/)
or a bare git directory (files are read with `git show`; blobs missing from a partial mirror are
handled as absent files).  Output, per run, one CSV

    t,ticks_left,ticks_right,x_gt,y_gt,theta_gt        [s, counts, counts, m, m, rad]

per dataset one geometry TOML, and runs.csv (per-run synchronisation and validation figures),
groups.csv (the mocap corrections of each marker set-up) and published_parameters.csv (data.xlsx /
data.xlsm).  README.md describes every step.

    python3 extract_optiodom_logs.py --repo <optiodom checkout or git dir> --out DIR \
        [--types square circular free ivanjko] [--published-all] [--commit HEAD]

The quantities estimated from the data (the robot's clock ratio, the heading offset and rotation-centre
offset of each marker set-up) are always estimated from all four path types, whatever --types selects,
so that every subset is processed identically.  Run time about 3-4 minutes.
"""
import argparse, csv, hashlib, io, math, os, subprocess, sys, zipfile
import xml.etree.ElementTree as ET
import numpy as np

FPS = 100.0
ALL_TYPES = ('square', 'circular', 'free', 'ivanjko')
MAX_GAP = 0.1            # s: never interpolate the ground truth across a longer gap between valid frames
LONG_RUN = 25.0          # s of motion: the clock ratio is estimated from the runs at least this long
JUMP_M, JUMP_RAD = 0.02, math.radians(5.0)   # a single-frame jump larger than this is a tracking glitch
SMOOTH_HALF = 4          # mocap frames each side of the centred local-linear smoothing (0.04 s)


# ----------------------------------------------------------------------------- repository access
class Source:
    """Files of the repository: a work tree (has data/diff) or a bare git directory."""

    def __init__(self, path, commit='HEAD'):
        self.path = path
        self.tree = os.path.isdir(os.path.join(path, 'data', 'diff'))
        self.commit = None
        if not self.tree:
            self.commit = self._git('rev-parse', commit).decode().strip()
            out = self._git('ls-tree', '-r', '--name-only', self.commit, 'data/').decode()
            self.names = set(out.splitlines())

    def _git(self, *args, check=True):
        p = subprocess.run(['git', '--git-dir', self.path, *args], capture_output=True)
        if check and p.returncode != 0:
            raise RuntimeError(f"git {' '.join(args)}: {p.stderr.decode().strip()}")
        return p.stdout if check else p

    def exists(self, rel):
        if self.tree:
            return os.path.isfile(os.path.join(self.path, rel))
        # a partial mirror may list a file whose blob is absent: treat it as missing
        return rel in self.names and self._git('cat-file', '-e', f'{self.commit}:{rel}', check=False).returncode == 0

    def read(self, rel):
        if self.tree:
            return open(os.path.join(self.path, rel), 'rb').read()
        return self._git('show', f'{self.commit}:{rel}')

    def text(self, rel):
        return self.read(rel).decode('utf-8-sig')

    def listdir(self, rel):
        rel = rel.rstrip('/') + '/'
        if self.tree:
            return sorted(os.listdir(os.path.join(self.path, rel)))
        return sorted({n[len(rel):].split('/')[0] for n in self.names if n.startswith(rel)})


# ----------------------------------------------------------------------------- readers
def read_metadata(text):
    md = {}
    for row in csv.reader(io.StringIO(text)):
        if row:
            md[row[0].strip()] = [v.strip() for v in row[1:] if v.strip() != '']
    f = lambda k: [float(v) for v in md.get(k, [])]
    return dict(type=md['type'][0], ngear=f('ngear')[0], encRes=f('encRes')[0], b0=f('Li')[0],
                D=f('Di'), N=int(f('N')[0]), imarkers=[int(v) for v in f('imarkers')],
                gt_ti=f('gt_ti'), gt_tf=f('gt_tf'), odo_ti=f('odo_ti'), odo_tf=f('odo_tf'))


def read_opti(text):
    """OptiTrack Motive CSV export (format 1.23). Empty cells (occlusions) -> NaN."""
    rows = list(csv.reader(io.StringIO(text)))
    hdr = rows[0]
    info = {hdr[i]: hdr[i + 1] for i in range(0, len(hdr) - 1, 2)}
    types, sub, axes = rows[2], rows[5], rows[6]
    assert info.get('Rotation Type') == 'YXZ' and info.get('Length Units') == 'Meters', info
    assert types[2:8] == ['Rigid Body'] * 6 and sub[2:5] == ['Rotation'] * 3 and sub[5:8] == ['Position'] * 3
    assert axes[2:5] == ['Y', 'X', 'Z'] and axes[5:8] == ['X', 'Y', 'Z']
    nrbm = types.count('Rigid Body Marker') // 4
    width = 9 + 4 * nrbm

    def num(c):
        c = c.strip()
        return float(c) if c else np.nan
    arr = np.array([[num(c) for c in r[:width]] + [np.nan] * (width - len(r[:width])) for r in rows[7:] if r])
    assert np.allclose(arr[:, 1], arr[:, 0] / FPS, atol=1e-6), 'frame times are not frame/100'
    return dict(info=info, t=arr[:, 1], rot=arr[:, 2:5], pos=arr[:, 5:8], nrbm=nrbm,
                markers=np.stack([arr[:, 9 + 4 * k:12 + 4 * k] for k in range(nrbm)], axis=1))


def read_odo(text):
    """Robot log of one run: time [s, robot clock], left and right tick increments per cycle."""
    a = np.loadtxt(io.StringIO(text), delimiter=',', ndmin=2)
    assert a.shape[1] == 3 and np.allclose(np.diff(a[:, 0]), 0.05, atol=1e-6), 'odometry rows are not 50 ms apart'
    return a


# ----------------------------------------------------------------------------- mocap geometry
def roty(th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def marker_calibration(cen, rb, imarkers):
    """Axle-midpoint offset in the rigid-body frame and heading offset, from the two static captures:
    <id>_robot-center.csv (extra markers on the wheel shafts, imarkers[0] = right wheel) and
    <id>_robot-diff.csv (the rigid body of the runs, robot not moved)."""
    mk = np.nanmean(cen['markers'], axis=0)
    m_right, m_left = mk[imarkers[0] - 1], mk[imarkers[1] - 1]
    c = 0.5 * (m_right + m_left)
    head_world = math.atan2(m_right[0] - c[0], m_right[2] - c[2]) + math.pi / 2
    yaw = np.deg2rad(rb['rot'][:, 0])
    yaw_cal = math.atan2(np.nanmean(np.sin(yaw)), np.nanmean(np.cos(yaw)))
    p_cal = np.nanmean(rb['pos'], axis=0)
    t_body = roty(yaw_cal).T @ (c - p_cal)
    dth = (head_world - yaw_cal + math.pi) % (2 * math.pi) - math.pi
    return dict(t_body=t_body, dth=dth, shaft_sep=float(np.linalg.norm(m_right - m_left)))


def axle_track(op, cal):
    """Per mocap frame: axle-midpoint floor position (u = world Z, v = world X; u x v = +Y = up, so
    counter-clockwise is positive) and heading (unwrapped); valid-frame mask (occlusions and
    single-frame tracking glitches are invalid)."""
    pos, yaw = op['pos'], np.deg2rad(op['rot'][:, 0])
    ok = np.isfinite(pos).all(1) & np.isfinite(yaw)
    tb = cal['t_body']
    cx = pos[:, 0] + np.cos(yaw) * tb[0] + np.sin(yaw) * tb[2]
    cz = pos[:, 2] - np.sin(yaw) * tb[0] + np.cos(yaw) * tb[2]
    P = np.stack([cz, cx], 1)
    H = np.full(len(yaw), np.nan)
    H[ok] = np.unwrap(yaw[ok]) + cal['dth']
    # glitches: a valid frame that jumps away from both valid neighbours
    iv = np.flatnonzero(ok)
    glitches = 0
    if len(iv) > 2:
        dp = np.linalg.norm(np.diff(P[iv], axis=0), axis=1)
        dh = np.abs(np.diff(H[iv]))
        jump = (dp > JUMP_M) | (dh > JUMP_RAD)
        bad = iv[1:-1][jump[:-1] & jump[1:]]
        glitches = len(bad)
        ok[bad] = False
        P[bad] = np.nan
        H[bad] = np.nan
    P[~ok] = np.nan
    P, H = smooth_frames(op['t'], P, H, ok)
    return dict(t=op['t'].copy(), P=P, H=H, ok=ok, occluded=int((~ok).sum()) - glitches, glitches=glitches,
                n_frames=len(ok))


def smooth_frames(t, P, H, ok, half=SMOOTH_HALF):
    """Centred local-linear fit over the valid frames within +-half frames (no lag; it removes frame-to-frame
    jitter of about 0.1-0.3 deg in heading).  Frames with fewer than half + 1 valid neighbours are kept raw."""
    n = len(t)
    Y = np.stack([P[:, 0], P[:, 1], H], 1)
    S = np.zeros((n, 5))
    SY, STY = np.zeros((n, 3)), np.zeros((n, 3))
    for o in range(-half, half + 1):
        idx = np.arange(n) + o
        inb = (idx >= 0) & (idx < n)
        j = np.clip(idx, 0, n - 1)
        m = (inb & ok[j] & ok).astype(float)
        dt = np.where(m > 0, t[j] - t, 0.0)
        y = np.where(m[:, None] > 0, np.nan_to_num(Y[j]), 0.0)
        S[:, 0] += m; S[:, 1] += m * dt; S[:, 2] += m * dt * dt
        SY += y; STY += dt[:, None] * y
    det = S[:, 0] * S[:, 2] - S[:, 1] ** 2
    good = ok & (S[:, 0] >= half + 1) & (det > 1e-12)
    fit = (S[:, 2, None] * SY - S[:, 1, None] * STY) / np.where(good, det, 1.0)[:, None]
    Y = np.where(good[:, None], fit, Y)
    return Y[:, :2].copy(), Y[:, 2].copy()


def sample_track(tr, tq, max_gap=MAX_GAP):
    """Linear interpolation of the track at times tq, only between valid frames <= max_gap apart;
    returns (n, 3) = x, y, heading, NaN where that is not possible."""
    iv = np.flatnonzero(tr['ok'])
    tv = tr['t'][iv]
    vals = np.stack([tr['P'][iv, 0], tr['P'][iv, 1], tr['H'][iv]], 1)
    out = np.full((len(tq), 3), np.nan)
    if len(tv) < 2:
        return out
    j = np.searchsorted(tv, tq + 1e-9, side='right')        # tv[j-1] <= tq < tv[j]
    lo, hi = np.clip(j - 1, 0, len(tv) - 1), np.clip(j, 0, len(tv) - 1)
    on = (j > 0) & (np.abs(tv[lo] - tq) <= 1e-9)
    between = (j > 0) & (j < len(tv)) & ~on & ((tv[hi] - tv[lo]) <= max_gap + 1e-9)
    w = (tq - tv[lo]) / np.where(tv[hi] > tv[lo], tv[hi] - tv[lo], 1.0)
    out[on] = vals[lo[on]]
    out[between] = vals[lo[between]] + w[between, None] * (vals[hi[between]] - vals[lo[between]])
    return out


def track_from_repo_sync(sync, gt_ti, c0):
    """Fallback when the raw mocap file is absent: the repository's synchronised file <id>_run-NN.csv
    (columns t, xgt, ygt, thgt, ticksR, ticksL) holds, for each odometry row t, the mocap frame nearest
    to gt_ti + c0 * t, expressed in the frame of the pose at gt_ti (checked on the runs that have both)."""
    tq = np.round((gt_ti + c0 * sync[:, 0]) * FPS) / FPS
    keep = np.concatenate([[True], np.diff(tq) > 1e-9])
    P = sync[keep, 1:3].copy()
    H = np.unwrap(sync[keep, 3])
    return dict(t=tq[keep], P=P, H=H, ok=np.isfinite(P).all(1) & np.isfinite(H), occluded=0, glitches=0,
                n_frames=int(keep.sum()))


# ----------------------------------------------------------------------------- odometry
def wheel_steps(ticks_l, ticks_r, d_left, d_right, tpr):
    """Wheel travel [m] of every step between consecutive samples of cumulative tick counts."""
    return math.pi * d_left * np.diff(ticks_l) / tpr, math.pi * d_right * np.diff(ticks_r) / tpr


def integrate(sl, sr, b, pose0=(0.0, 0.0, 0.0), exact=True):
    """Odometry poses after each step (len(sl) + 1 rows); exact constant-curvature arcs or forward Euler."""
    x0, y0, th0 = pose0
    ds, dth = 0.5 * (sr + sl), (sr - sl) / b
    th = th0 + np.concatenate([[0.0], np.cumsum(dth)])
    if exact:
        half = dth / 2
        f = np.where(np.abs(half) < 1e-8, 1.0 - half ** 2 / 6, np.sin(half) / np.where(half == 0, 1, half))
        ang = th[:-1] + half
        dx, dy = ds * f * np.cos(ang), ds * f * np.sin(ang)
    else:
        dx, dy = ds * np.cos(th[:-1]), ds * np.sin(th[:-1])
    return np.stack([x0 + np.concatenate([[0.0], np.cumsum(dx)]), y0 + np.concatenate([[0.0], np.cumsum(dy)]), th], 1)


# ----------------------------------------------------------------------------- clock synchronisation
SYNC_K = 10              # odometry samples (about 0.5 s) over which motion is compared for the clock fit


def odo_features(sl, sr, b, K=SYNC_K):
    """Nominal-odometry chord (projected on the mean heading) and heading change over K samples."""
    od = integrate(sl, sr, b)
    d = od[K:, :2] - od[:-K, :2]
    hm = 0.5 * (od[K:, 2] + od[:-K, 2])
    return d[:, 0] * np.cos(hm) + d[:, 1] * np.sin(hm), od[K:, 2] - od[:-K, 2], b


def sync_cost(tr, tq, feats, K=SYNC_K):
    """Mismatch between mocap and odometry motion over K-sample windows when odometry sample k is
    taken at mocap time tq[k] (free gains absorb the geometry error; heading weighted by b/2)."""
    dist_o, dth_o, b = feats
    g = sample_track(tr, tq)
    d = g[K:, :2] - g[:-K, :2]
    hm = 0.5 * (g[K:, 2] + g[:-K, 2])
    dist_gt, dth_gt = d[:, 0] * np.cos(hm) + d[:, 1] * np.sin(hm), g[K:, 2] - g[:-K, 2]
    m = np.isfinite(dist_gt) & np.isfinite(dth_gt)
    if m.sum() < 10:
        return np.inf
    r = 0.0
    for gt, od, wgt in ((dist_gt[m], dist_o[m], 1.0), (dth_gt[m], dth_o[m], (b / 2) ** 2)):
        den = np.sum(od ** 2)
        k = np.sum(od * gt) / den if den > 0 else 0.0
        r += wgt * np.sum((gt - k * od) ** 2)
    return r / m.sum()


def fit_clock(tr, tod, feats, a0, c0, fix_c=None):
    """Mocap time of odometry sample k: a + c * tod[k] (grid search, then pattern search), with the
    mid-run time m = a + c * tmid as parameter so that offset and rate are decorrelated."""
    tmid = 0.5 * tod[-1]
    f = lambda m, c: sync_cost(tr, m + c * (tod - tmid), feats)
    cs = [fix_c] if fix_c else c0 + np.arange(-0.01, 0.01001, 0.0005)
    m0 = a0 + c0 * tmid
    r, m, c = min((f(m, c), m, c) for c in cs for m in np.arange(m0 - 0.6, m0 + 0.6001, 0.02))
    sm, sc = 0.01, (0.0 if fix_c else 0.00025)
    while sm > 1e-4:
        cand = min((f(m + dm, c + dc), m + dm, c + dc) for dm in (-sm, 0, sm) for dc in {0.0, -sc, sc})
        if cand[0] >= r:
            sm, sc = sm / 2, sc / 2
        else:
            r, m, c = cand
    return m - c * tmid, c, r


# ----------------------------------------------------------------------------- published parameters
NS = {'m': 'http://schemas.openxmlformats.org/spreadsheetml/2006/main',
      'r': 'http://schemas.openxmlformats.org/officeDocument/2006/relationships'}
SHEETS = (('diff-UMBmark', 'umbmark'), ('diff-Jung&Chung', 'jung-chung'), ('diff-Ivanjko', 'ivanjko'),
          ('diff-Sousa', 'optiodom'))


def xlsx_rows(data, sheet_name):
    """(row number, {column letter: value}) of one sheet of an .xlsx/.xlsm (standard library only)."""
    z = zipfile.ZipFile(io.BytesIO(data))
    ss = [''.join(t.text or '' for t in si.iter('{%s}t' % NS['m']))
          for si in ET.fromstring(z.read('xl/sharedStrings.xml')).findall('m:si', NS)]
    wb = ET.fromstring(z.read('xl/workbook.xml'))
    rel = {r.get('Id'): r.get('Target') for r in ET.fromstring(z.read('xl/_rels/workbook.xml.rels'))}
    for sh in wb.find('m:sheets', NS):
        if sh.get('name') == sheet_name:
            tgt = rel[sh.get('{%s}id' % NS['r'])].lstrip('/')
            root = ET.fromstring(z.read(tgt if tgt.startswith('xl/') else 'xl/' + tgt))
            for row in root.iter('{%s}row' % NS['m']):
                cells = {}
                for c in row.findall('m:c', NS):
                    v = c.find('m:v', NS)
                    if v is None:
                        continue
                    cells[''.join(ch for ch in c.get('r') if ch.isalpha())] = ss[int(v.text)] if c.get('t') == 's' else v.text
                yield int(row.get('r')), cells


def published_parameters(src):
    """Calibrated (b, Dr, Dl) of every differential-drive method row in data/data.xlsx and data.xlsm.
    Sheet columns: A dataset, B-D initial L (= wheelbase), D(1) = Dr, D(2) = Dl; I-K final L, Dr, Dl.
    A row '(without worse runs[: N])' refers to the dataset row above it; 'all data' to every dataset."""
    out, seen = [], set()
    for fname in ('data.xlsx', 'data.xlsm'):
        rel = f'data/{fname}'
        if not src.exists(rel):
            continue
        data = src.read(rel)
        for sheet, method in SHEETS:
            block, last = 'main', None
            for r, c in xlsx_rows(data, sheet):
                a = c.get('A', '').strip()
                if a.startswith('article'):
                    block = 'article'
                    continue
                if a.startswith('diff/'):
                    typ, dsid, variant = a.split('/')[1], a.split('/')[2], block
                    last = (typ, dsid, c)
                elif a == 'all data':
                    typ, dsid, variant = 'all', 'all', 'all-datasets'
                    last = (typ, dsid, c)
                elif a.startswith('(without worse runs') and last:
                    typ, dsid = last[0], last[1]
                    tail = a[len('(without worse runs'):].strip(' :)')
                    variant = ('all-datasets-' if typ == 'all' else '') + 'without-worst-runs' + (f' ({tail})' if tail else '')
                else:
                    continue
                if 'I' not in c:
                    continue
                init = c if 'B' in c else last[2]
                num = lambda v: '' if v in (None, '') else f'{float(v):.10g}'
                row = dict(method=method, type=typ, id=dsid, variant=variant,
                           b_init=num(init.get('B')), dR_init=num(init.get('C')), dL_init=num(init.get('D')),
                           b=num(c['I']), dR=num(c['J']), dL=num(c['K']), source=f"data/{fname}, sheet '{sheet}', row {r}")
                key = (method, typ, dsid, variant, row['b'], row['dR'], row['dL'])
                if key not in seen:
                    seen.add(key)
                    out.append(row)
    return out


# ----------------------------------------------------------------------------- main pipeline
def fmt(v, nd):
    return '' if not np.isfinite(v) else f'{v:.{nd}f}'


def load_dataset(src, typ, dsid):
    base = f'data/diff/{typ}/{dsid}'
    md = read_metadata(src.text(f'{base}/{dsid}_metadata.csv'))
    assert md['type'] == 'diff'
    cen_b, rb_b = src.read(f'{base}/{dsid}_robot-center.csv'), src.read(f'{base}/{dsid}_robot-diff.csv')
    group = hashlib.sha1(cen_b + b'\0' + rb_b + repr(md['imarkers']).encode()).hexdigest()[:10]
    cen, rb = read_opti(cen_b.decode('utf-8-sig')), read_opti(rb_b.decode('utf-8-sig'))
    cal = marker_calibration(cen, rb, md['imarkers'])
    cal['capture'] = cen['info'].get('Take Name', '')
    return base, md, cal, group


def load_run(src, base, dsid, md, cal, j):
    odo = read_odo(src.text(f'{base}/{dsid}_run-{j:02d}_odo.csv'))
    gt_ti, gt_tf, odo_ti, odo_tf = (md[k][j - 1] for k in ('gt_ti', 'gt_tf', 'odo_ti', 'odo_tf'))
    c0 = (gt_tf - gt_ti) / (odo_tf - odo_ti)
    a0 = gt_ti - c0 * odo_ti
    opti = f'{base}/{dsid}_run-{j:02d}_opti.csv'
    if src.exists(opti):
        op = read_opti(src.text(opti))
        tr, source = axle_track(op, cal), 'mocap'
        take = op['info'].get('Take Name', '')
    else:
        sync = np.loadtxt(io.StringIO(src.text(f'{base}/{dsid}_run-{j:02d}.csv')), delimiter=',', ndmin=2)
        n = len(sync)
        assert np.array_equal(sync[:, 4], odo[:n, 2]) and np.array_equal(sync[:, 5], odo[:n, 1]), 'sync ticks differ'
        tr, source = track_from_repo_sync(sync, gt_ti, c0), 'repo-sync (raw mocap file absent)'
        take = ''
    assert odo[0, 1] == 0 and odo[0, 2] == 0, 'first odometry row is not at rest'
    ticks_l, ticks_r = np.cumsum(odo[:, 1]).astype(np.int64), np.cumsum(odo[:, 2]).astype(np.int64)
    tod = odo[:, 0] - odo[0, 0]
    moving = np.flatnonzero((odo[:, 1] != 0) | (odo[:, 2] != 0))
    return dict(j=j, tod=tod, ticks_l=ticks_l, ticks_r=ticks_r, track=tr, source=source, take=take,
                a0=a0, c0=c0, onset=int(moving[0]) if len(moving) else 0,
                motion_s=float((moving[-1] - moving[0]) * 0.05) if len(moving) else 0.0)


def velocity_stats(g, t):
    """Forward/lateral velocity (in the marker-heading frame) and yaw rate from the ground truth sampled
    on the odometry grid (central differences over +-2 samples)."""
    k = 2
    dt = t[2 * k:] - t[:-2 * k]
    v = (g[2 * k:, :2] - g[:-2 * k, :2]) / dt[:, None]
    w = (g[2 * k:, 2] - g[:-2 * k, 2]) / dt
    h = g[k:-k, 2]
    vlong = v[:, 0] * np.cos(h) + v[:, 1] * np.sin(h)
    vlat = -v[:, 0] * np.sin(h) + v[:, 1] * np.cos(h)
    m = np.isfinite(vlong) & np.isfinite(vlat) & np.isfinite(w) & ((np.abs(vlong) > 0.01) | (np.abs(w) > 0.05))
    return vlong[m], vlat[m], w[m]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repo', required=True, help='optiodom work tree or bare git directory')
    ap.add_argument('--commit', default='HEAD', help='commit to read from a git directory')
    ap.add_argument('--out', required=True)
    ap.add_argument('--types', nargs='+', default=list(ALL_TYPES), choices=ALL_TYPES,
                    help='path types to write (the corrections are always estimated from all four)')
    ap.add_argument('--published-all', action='store_true',
                    help='published_parameters.csv with every row (default: the rows of the written types)')
    a = ap.parse_args()
    src = Source(a.repo, a.commit)
    os.makedirs(a.out, exist_ok=True)

    # ---- pass 1: every dataset and run of the four path types; clock fit of the long runs
    datasets, groups = [], {}
    for typ in ALL_TYPES:
        for dsid in src.listdir(f'data/diff/{typ}'):
            base, md, cal, group = load_dataset(src, typ, dsid)
            runs = [load_run(src, base, dsid, md, cal, j) for j in range(1, md['N'] + 1)]
            ds = dict(type=typ, id=dsid, md=md, cal=cal, group=group, runs=runs)
            datasets.append(ds)
            groups.setdefault(group, dict(cal=cal, datasets=[], c_long=[]))['datasets'].append(ds)
            tpr = md['ngear'] * md['encRes']
            for r in runs:
                r['tpr'] = tpr
                sl, sr = wheel_steps(r['ticks_l'], r['ticks_r'], md['D'][1], md['D'][0], tpr)
                r['feats'] = odo_features(sl, sr, md['b0'])
                if r['motion_s'] >= LONG_RUN:
                    r['a'], r['c'], r['sync_cost'] = fit_clock(r['track'], r['tod'], r['feats'], r['a0'], r['c0'])
                    groups[group]['c_long'].append(r['c'])
            print(f'{typ}/{dsid}: {len(runs)} runs, group {group}', file=sys.stderr, flush=True)
    c_all = [c for g in groups.values() for c in g['c_long']]
    for gk, g in groups.items():
        cs = g['c_long'] if len(g['c_long']) >= 3 else c_all
        g['c_median'] = float(np.median(cs))
        for ds in g['datasets']:
            for r in ds['runs']:
                # the clock ratio is a property of the robot's control loop: the per-run fits of the long runs
                # scatter around one value (it is poorly determined where the motion is steady), so every
                # run uses the median of its marker set-up and only the offset is fitted per run
                r['c_fit'] = r.get('c', float('nan'))
                r['a'], r['c'], r['sync_cost'] = fit_clock(r['track'], r['tod'], r['feats'], r['a0'], r['c0'],
                                                           fix_c=g['c_median'])
                r['t'] = r['c'] * r['tod']
                r['g_raw'] = sample_track(r['track'], r['a'] + r['t'])

    # ---- pass 2: per marker set-up, lateral velocity = e * yaw rate + kappa * forward velocity
    for gk, g in groups.items():
        VL, VT, W = [], [], []
        for ds in g['datasets']:
            for r in ds['runs']:
                vl, vt, w = velocity_stats(r['g_raw'], r['t'])
                VL.append(vl); VT.append(vt); W.append(w)
        VL, VT, W = np.concatenate(VL), np.concatenate(VT), np.concatenate(W)
        A = np.stack([W, VL], 1)
        sel = np.ones(len(A), bool)
        for _ in range(2):                      # one re-fit without gross outliers
            sol, *_ = np.linalg.lstsq(A[sel], VT[sel], rcond=None)
            res = VT - A @ sol
            s = np.std(res[sel])
            sel = np.abs(res) < 5 * s
        cov = np.linalg.inv(A[sel].T @ A[sel]) * np.var(res[sel])
        g['e'], g['kappa'] = float(sol[0]), float(sol[1])
        g['e_std'], g['kappa_std'] = float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1]))
        g['n_samples'] = int(sel.sum())

    # ---- write the selected path types
    with open(os.path.join(a.out, 'groups.csv'), 'w', newline='') as f:
        w = csv.writer(f, lineterminator='\n')
        w.writerow(['group', 'datasets', 'capture', 'axle_offset_body_x_mm', 'axle_offset_body_z_mm', 'heading_offset_deg',
                    'shaft_marker_sep_mm', 'clock_ratio_median', 'n_long_runs', 'heading_correction_deg',
                    'heading_correction_std_deg', 'point_shift_mm', 'point_shift_std_mm', 'n_velocity_samples'])
        for gk, g in groups.items():
            if not any(ds['type'] in a.types for ds in g['datasets']):
                continue
            cal = g['cal']
            w.writerow([gk, ' '.join(f"{ds['type']}/{ds['id']}" for ds in g['datasets'] if ds['type'] in a.types),
                        cal['capture'], f"{cal['t_body'][0] * 1e3:.2f}", f"{cal['t_body'][2] * 1e3:.2f}",
                        f"{math.degrees(cal['dth']):.3f}", f"{cal['shaft_sep'] * 1e3:.1f}", f"{g['c_median']:.5f}",
                        len(g['c_long']), f"{math.degrees(g['kappa']):.3f}", f"{math.degrees(g['kappa_std']):.3f}",
                        f"{g['e'] * 1e3:.2f}", f"{g['e_std'] * 1e3:.2f}", g['n_samples']])

    summary = []
    for ds in datasets:
        if ds['type'] not in a.types:
            continue
        md, g = ds['md'], groups[ds['group']]
        d = os.path.join(a.out, ds['type'], ds['id'])
        os.makedirs(d, exist_ok=True)
        tpr = md['ngear'] * md['encRes']
        with open(os.path.join(d, f"{ds['id']}.toml"), 'w') as f:
            f.write(f"# Nominal geometry of optiodom dataset diff/{ds['type']}/{ds['id']} "
                    f"(from {ds['id']}_metadata.csv: Li, Di = [Dr, Dl], ngear x encRes)\n"
                    f"[geometry]\nd_right = {md['D'][0]}\nd_left = {md['D'][1]}\nwheelbase = {md['b0']}\n"
                    f"ticks_per_rev = {tpr:g}\ncounter_bits = 32\n")
        for r in ds['runs']:
            gr = r['g_raw']
            # corrections of the marker set-up: kinematic heading and rotation centre
            h = gr[:, 2] + g['kappa']
            x = gr[:, 0] - g['e'] * np.cos(gr[:, 2])
            y = gr[:, 1] - g['e'] * np.sin(gr[:, 2])
            # start frame: median pose over the rest before the first tick
            rest = np.arange(0, max(r['onset'], 1))
            rest = rest[np.isfinite(h[rest])]
            if len(rest) == 0:
                rest = np.flatnonzero(np.isfinite(h))[:1]
            x0, y0, h0 = np.median(x[rest]), np.median(y[rest]), np.median(h[rest])
            cth, sth = math.cos(h0), math.sin(h0)
            X = cth * (x - x0) + sth * (y - y0)
            Y = -sth * (x - x0) + cth * (y - y0)
            TH = h - h0
            name = f"{ds['id']}_run-{r['j']:02d}.csv"
            with open(os.path.join(d, name), 'w', newline='') as f:
                f.write('t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n')
                for k in range(len(r['t'])):
                    f.write(f"{r['t'][k]:.5f},{r['ticks_l'][k]},{r['ticks_r'][k]},{fmt(X[k], 5)},{fmt(Y[k], 5)},{fmt(TH[k], 6)}\n")
            # validation: nominal odometry over the whole run, anchored at the first ground truth
            have = np.flatnonzero(np.isfinite(TH))
            i0, i1 = have[0], have[-1]
            sl, sr = wheel_steps(r['ticks_l'][i0:i1 + 1], r['ticks_r'][i0:i1 + 1], md['D'][1], md['D'][0], tpr)
            res = {}
            for mode in ('exact', 'euler'):
                od = integrate(sl, sr, md['b0'], (X[i0], Y[i0], TH[i0]), exact=(mode == 'exact'))
                res[mode] = (math.hypot(od[-1, 0] - X[i1], od[-1, 1] - Y[i1]), od[-1, 2] - TH[i1])
            path_odo = float(np.sum(np.abs(0.5 * (sl + sr))))
            # scale check of ticks_per_rev: straight stretches (5 s windows, odometry heading change < 1 deg,
            # chord > 0.15 m): ground-truth chord / nominal-odometry chord
            od = integrate(*wheel_steps(r['ticks_l'], r['ticks_r'], md['D'][1], md['D'][0], tpr), md['b0'])
            nw = int(round(5.0 / (r['c'] * 0.05)))
            ratios = []
            for k0 in range(0, len(od) - nw, nw // 2):
                k1 = k0 + nw
                co = math.hypot(od[k1, 0] - od[k0, 0], od[k1, 1] - od[k0, 1])
                if abs(od[k1, 2] - od[k0, 2]) < math.radians(1) and co > 0.15 and np.isfinite(X[[k0, k1]]).all():
                    ratios.append(math.hypot(X[k1] - X[k0], Y[k1] - Y[k0]) / co)
            summary.append(dict(
                type=ds['type'], id=ds['id'], run=r['j'], file=f"{ds['type']}/{ds['id']}/{name}",
                gt_source=r['source'], optitrack_take=r['take'], marker_setup=ds['group'], rows=len(r['t']),
                rows_with_gt=len(have), duration_s=float(r['t'][-1]), motion_onset_row=r['onset'],
                mocap_time_of_row0_s=r['a'], clock_ratio=r['c'], clock_ratio_this_run_fit=r['c_fit'],
                repo_mocap_time_of_row0_s=r['a0'], repo_clock_ratio=r['c0'], sync_residual_mm=math.sqrt(r['sync_cost']) * 1e3,
                occluded_frames=r['track']['occluded'], glitch_frames=r['track']['glitches'],
                odo_path_m=path_odo, gt_turn_deg=math.degrees(TH[i1] - TH[i0]),
                straight_windows=len(ratios), straight_gt_over_odo=float(np.median(ratios)) if ratios else float('nan'),
                nominal_end_error_mm=res['exact'][0] * 1e3, nominal_end_heading_error_deg=math.degrees(res['exact'][1]),
                nominal_end_error_euler_mm=res['euler'][0] * 1e3,
                nominal_end_heading_error_euler_deg=math.degrees(res['euler'][1]),
                max_abs_ticks=int(max(np.abs(r['ticks_l']).max(), np.abs(r['ticks_r']).max()))))
    cols = list(summary[0].keys())
    with open(os.path.join(a.out, 'runs.csv'), 'w', newline='') as f:
        w = csv.writer(f, lineterminator='\n')
        w.writerow(cols)
        for s in summary:
            w.writerow([f'{v:.6g}' if isinstance(v, float) else v for v in (s[c] for c in cols)])
    pub = [p for p in published_parameters(src) if a.published_all or p['type'] in a.types]
    with open(os.path.join(a.out, 'published_parameters.csv'), 'w', newline='') as f:
        cols = ['method', 'type', 'id', 'variant', 'b_init', 'dR_init', 'dL_init', 'b', 'dR', 'dL', 'source']
        w = csv.writer(f, lineterminator='\n')
        w.writerow(cols)
        for p in pub:
            w.writerow([p[c] for c in cols])
    for s in summary:
        print(f"{s['file']}: {s['rows']} rows ({s['rows_with_gt']} with gt), {s['duration_s']:.1f} s, "
              f"path {s['odo_path_m']:.2f} m, turn {s['gt_turn_deg']:+.0f} deg, nominal odometry end error "
              f"{s['nominal_end_error_mm']:.1f} mm {s['nominal_end_heading_error_deg']:+.2f} deg [{s['gt_source']}]")


if __name__ == '__main__':
    main()
