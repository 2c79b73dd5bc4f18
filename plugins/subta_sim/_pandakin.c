/* Panda arm kinematics in C: forward kinematics and the joint-limited damped-least-squares IK of
 * subta_sim.kinematic (optional extension; without it the same steps run in Python).
 *
 * fk(q, base_p, base_r) and dls(...) follow subta_sim/kinematic.py's _fk_floats and
 * KinematicRobot._ik step by step. The forward kinematics is the same sequence of double
 * operations as _fk_floats (built with -ffp-contract=off), so its results are equal to the last
 * bit. The IK's linear algebra (J J^T + l^2 I, the 6x6 solve) is a Cholesky factorisation here
 * and LAPACK's LU in numpy, so its results differ in the last bits and sessions built on it can
 * drift apart over time from the Python path's.
 *
 * The chain's constants (each joint's origin in its parent frame and the rotation of its rpy,
 * the tool offset and yaw) are set once from Python (set_chain), so both paths use the same
 * numbers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

static double ORG[7][3];
static double ROT[7][9];
static double TOOL_Z = 0.0, TOOL_YAW = 0.0;
static int CHAIN_SET = 0;

static int read_doubles(PyObject *seq, double *out, Py_ssize_t n, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n, PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(items[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
    }
    Py_DECREF(fast);
    return 0;
}

static PyObject *list_of(const double *v, int n) {
    PyObject *l = PyList_New(n);
    if (!l) return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(l);
            return NULL;
        }
        PyList_SET_ITEM(l, i, f);
    }
    return l;
}

/* set_chain(origins, tool_z, tool_yaw): origins is 7 sequences of 12 floats (xyz, then the
 * rotation of the joint origin's rpy, row-major). */
static PyObject *set_chain(PyObject *self, PyObject *args) {
    PyObject *origins;
    double tz, tyaw;
    if (!PyArg_ParseTuple(args, "Odd", &origins, &tz, &tyaw)) return NULL;
    PyObject *fast = PySequence_Fast(origins, "origins");
    if (!fast) return NULL;
    if (PySequence_Fast_GET_SIZE(fast) != 7) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "origins: expected 7 joints");
        return NULL;
    }
    double buf[12];
    for (int j = 0; j < 7; j++) {
        if (read_doubles(PySequence_Fast_GET_ITEM(fast, j), buf, 12, "origin") < 0) {
            Py_DECREF(fast);
            return NULL;
        }
        memcpy(ORG[j], buf, 3 * sizeof(double));
        memcpy(ROT[j], buf + 3, 9 * sizeof(double));
    }
    Py_DECREF(fast);
    TOOL_Z = tz;
    TOOL_YAW = tyaw;
    CHAIN_SET = 1;
    Py_RETURN_NONE;
}

/* _fk_floats, operation for operation. ax_o / ax_z: each joint's origin and z axis (may be NULL);
 * fr_p / fr_r: each joint's frame after its rotation, origin and rotation (may be NULL). */
static void fk(const double q[7], const double bp[3], const double br[9], double p_out[3], double r_out[9],
               double ax_o[7][3], double ax_z[7][3], double fr_p[][3], double fr_r[][9]) {
    double px = bp[0], py = bp[1], pz = bp[2];
    double r[9];
    memcpy(r, br, sizeof r);
    for (int j = 0; j < 7; j++) {
        const double ox = ORG[j][0], oy = ORG[j][1], oz = ORG[j][2];
        const double *a = ROT[j];
        double r0 = r[0], r1 = r[1], r2 = r[2], r3 = r[3], r4 = r[4], r5 = r[5], r6 = r[6], r7 = r[7], r8 = r[8];
        double nx = px + r0 * ox + r1 * oy + r2 * oz;
        double ny = py + r3 * ox + r4 * oy + r5 * oz;
        double nz = pz + r6 * ox + r7 * oy + r8 * oz;
        px = nx;
        py = ny;
        pz = nz;
        r[0] = r0 * a[0] + r1 * a[3] + r2 * a[6];
        r[1] = r0 * a[1] + r1 * a[4] + r2 * a[7];
        r[2] = r0 * a[2] + r1 * a[5] + r2 * a[8];
        r[3] = r3 * a[0] + r4 * a[3] + r5 * a[6];
        r[4] = r3 * a[1] + r4 * a[4] + r5 * a[7];
        r[5] = r3 * a[2] + r4 * a[5] + r5 * a[8];
        r[6] = r6 * a[0] + r7 * a[3] + r8 * a[6];
        r[7] = r6 * a[1] + r7 * a[4] + r8 * a[7];
        r[8] = r6 * a[2] + r7 * a[5] + r8 * a[8];
        if (ax_o) {
            ax_o[j][0] = px;
            ax_o[j][1] = py;
            ax_o[j][2] = pz;
            ax_z[j][0] = r[2];
            ax_z[j][1] = r[5];
            ax_z[j][2] = r[8];
        }
        double c = cos(q[j]), sn = sin(q[j]);
        r0 = r[0]; r1 = r[1]; r3 = r[3]; r4 = r[4]; r6 = r[6]; r7 = r[7];
        r[0] = c * r0 + sn * r1; r[1] = c * r1 - sn * r0;
        r[3] = c * r3 + sn * r4; r[4] = c * r4 - sn * r3;
        r[6] = c * r6 + sn * r7; r[7] = c * r7 - sn * r6;
        if (fr_p) {
            fr_p[j][0] = px;
            fr_p[j][1] = py;
            fr_p[j][2] = pz;
            memcpy(fr_r[j], r, sizeof r);
        }
    }
    double tz = TOOL_Z;
    double nx = px + r[2] * tz, ny = py + r[5] * tz, nz = pz + r[8] * tz;
    double c = cos(TOOL_YAW), sn = sin(TOOL_YAW);
    double r0 = r[0], r1 = r[1], r3 = r[3], r4 = r[4], r6 = r[6], r7 = r[7];
    r[0] = c * r0 + sn * r1; r[1] = c * r1 - sn * r0;
    r[3] = c * r3 + sn * r4; r[4] = c * r4 - sn * r3;
    r[6] = c * r6 + sn * r7; r[7] = c * r7 - sn * r6;
    p_out[0] = nx;
    p_out[1] = ny;
    p_out[2] = nz;
    memcpy(r_out, r, sizeof r);
}

static PyObject *py_fk(PyObject *self, PyObject *args) {
    PyObject *oq, *obp, *obr;
    if (!PyArg_ParseTuple(args, "OOO", &oq, &obp, &obr)) return NULL;
    if (!CHAIN_SET) {
        PyErr_SetString(PyExc_RuntimeError, "set_chain() first");
        return NULL;
    }
    double q[7], bp[3], br[9], p[3], r[9];
    if (read_doubles(oq, q, 7, "q") < 0 || read_doubles(obp, bp, 3, "base_p") < 0 || read_doubles(obr, br, 9, "base_r") < 0)
        return NULL;
    fk(q, bp, br, p, r, NULL, NULL, NULL, NULL);
    PyObject *lp = list_of(p, 3), *lr = list_of(r, 9);
    if (!lp || !lr) {
        Py_XDECREF(lp);
        Py_XDECREF(lr);
        return NULL;
    }
    return Py_BuildValue("NN", lp, lr);
}

/* Solve (A) y = b for a symmetric positive definite n x n A (row-major), by Cholesky. Returns 0,
 * or -1 where A is not positive definite (cannot happen with l^2 > 0; then the caller stops). */
static int spd_solve(double *A, double *b, int n) {
    for (int j = 0; j < n; j++) {
        double s = A[j * n + j];
        for (int k = 0; k < j; k++) s -= A[j * n + k] * A[j * n + k];
        if (!(s > 0.0)) return -1;
        double d = sqrt(s);
        A[j * n + j] = d;
        for (int i = j + 1; i < n; i++) {
            double t = A[i * n + j];
            for (int k = 0; k < j; k++) t -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = t / d;
        }
    }
    for (int i = 0; i < n; i++) { /* L z = b */
        double t = b[i];
        for (int k = 0; k < i; k++) t -= A[i * n + k] * b[k];
        b[i] = t / A[i * n + i];
    }
    for (int i = n - 1; i >= 0; i--) { /* L^T y = z */
        double t = b[i];
        for (int k = i + 1; k < n; k++) t -= A[k * n + i] * b[k];
        b[i] = t / A[i * n + i];
    }
    return 0;
}

/* dls(seed, pos, rot, base_p, base_r, lo, hi, rest, gain, iterations, lam2, tol_m, stall)
 * -> (q, at_limit, resid): subta_sim.kinematic.KinematicRobot._ik's loop (see there). */
static PyObject *py_dls(PyObject *self, PyObject *args) {
    PyObject *oseed, *opos, *orot, *obp, *obr, *olo, *ohi, *orest, *ogain;
    int n_it;
    double lam2, tol, stall;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOiddd", &oseed, &opos, &orot, &obp, &obr, &olo, &ohi, &orest, &ogain,
                          &n_it, &lam2, &tol, &stall))
        return NULL;
    if (!CHAIN_SET) {
        PyErr_SetString(PyExc_RuntimeError, "set_chain() first");
        return NULL;
    }
    double q[7], pos[3], t[9], bp[3], br[9], lo[7], hi[7], rest[7], gain[7];
    if (read_doubles(oseed, q, 7, "seed") < 0 || read_doubles(opos, pos, 3, "pos") < 0 ||
        read_doubles(orot, t, 9, "rot") < 0 || read_doubles(obp, bp, 3, "base_p") < 0 ||
        read_doubles(obr, br, 9, "base_r") < 0 || read_doubles(olo, lo, 7, "lo") < 0 ||
        read_doubles(ohi, hi, 7, "hi") < 0 || read_doubles(orest, rest, 7, "rest") < 0 ||
        read_doubles(ogain, gain, 7, "gain") < 0)
        return NULL;
    for (int i = 0; i < 7; i++) q[i] = fmin(fmax(q[i], lo[i]), hi[i]);
    int at_limit = 0;
    double resid = INFINITY;
    for (int it = 0; it <= n_it; it++) {
        double c[3], rl[9], ao[7][3], az[7][3];
        fk(q, bp, br, c, rl, ao, az, NULL, NULL);
        const double ex = pos[0] - c[0], ey = pos[1] - c[1], ez = pos[2] - c[2];
        const double r00 = rl[0], r01 = rl[1], r02 = rl[2], r10 = rl[3], r11 = rl[4], r12 = rl[5];
        const double r20 = rl[6], r21 = rl[7], r22 = rl[8];
        const double t00 = t[0], t01 = t[1], t02 = t[2], t10 = t[3], t11 = t[4], t12 = t[5];
        const double t20 = t[6], t21 = t[7], t22 = t[8];
        double wx = 0.5 * ((t20 * r10 + t21 * r11 + t22 * r12) - (t10 * r20 + t11 * r21 + t12 * r22));
        double wy = 0.5 * ((t00 * r20 + t01 * r21 + t02 * r22) - (t20 * r00 + t21 * r01 + t22 * r02));
        double wz = 0.5 * ((t10 * r00 + t11 * r01 + t12 * r02) - (t00 * r10 + t01 * r11 + t02 * r12));
        double tr = (t00 * r00 + t01 * r01 + t02 * r02 + t10 * r10 + t11 * r11 + t12 * r12
                     + t20 * r20 + t21 * r21 + t22 * r22);
        double sn = sqrt(wx * wx + wy * wy + wz * wz);
        double ang = atan2(sn, (tr - 1.0) / 2.0);
        double k = sn > 1e-12 ? ang / sn : 0.0;
        double en = sqrt(ex * ex + ey * ey + ez * ez);
        double prev = resid;
        resid = en + 0.1 * ang;
        if ((en < tol && ang < 10.0 * tol) || it == n_it) break;
        if (it >= 3 && resid > stall * prev) break;
        double jac[6][7];
        for (int j = 0; j < 7; j++) {
            double dx = c[0] - ao[j][0], dy = c[1] - ao[j][1], dz = c[2] - ao[j][2];
            double zx = az[j][0], zy = az[j][1], zz = az[j][2];
            jac[0][j] = zy * dz - zz * dy;
            jac[1][j] = zz * dx - zx * dz;
            jac[2][j] = zx * dy - zy * dx;
            jac[3][j] = 0.1 * zx;
            jac[4][j] = 0.1 * zy;
            jac[5][j] = 0.1 * zz;
        }
        const double err[6] = {ex, ey, ez, 0.1 * k * wx, 0.1 * k * wy, 0.1 * k * wz};
        double pull[7], dq[7];
        for (int j = 0; j < 7; j++) pull[j] = gain[j] * (rest[j] - q[j]);
        int free_[7] = {1, 1, 1, 1, 1, 1, 1};
        for (int pass = 0; pass < 3; pass++) {
            double A[36], y[6];
            for (int a = 0; a < 6; a++) {
                for (int b = 0; b < 6; b++) {
                    double s = 0.0;
                    for (int j = 0; j < 7; j++)
                        if (free_[j]) s += jac[a][j] * jac[b][j];
                    A[a * 6 + b] = s + (a == b ? lam2 : 0.0);
                }
                double s = 0.0;
                for (int j = 0; j < 7; j++)
                    if (free_[j]) s += jac[a][j] * pull[j];
                y[a] = err[a] - s;
            }
            if (spd_solve(A, y, 6) < 0) {
                for (int j = 0; j < 7; j++) dq[j] = 0.0;
                break;
            }
            for (int j = 0; j < 7; j++) {
                if (!free_[j]) {
                    dq[j] = 0.0;
                    continue;
                }
                double s = 0.0;
                for (int a = 0; a < 6; a++) s += jac[a][j] * y[a];
                dq[j] = s + pull[j];
            }
            int any = 0, blocked[7];
            for (int j = 0; j < 7; j++) {
                blocked[j] = (q[j] + dq[j] < lo[j] && dq[j] < 0.0 && q[j] <= lo[j] + 1e-6) ||
                             (q[j] + dq[j] > hi[j] && dq[j] > 0.0 && q[j] >= hi[j] - 1e-6);
                any |= blocked[j];
            }
            if (!any) break;
            at_limit = 1;
            int left = 0;
            for (int j = 0; j < 7; j++) {
                if (blocked[j]) free_[j] = 0;
                left |= free_[j];
            }
            if (!left) {
                for (int j = 0; j < 7; j++) dq[j] = 0.0;
                break;
            }
            if (pass == 2) { /* the Python loop leaves the last pass's step (with blocked joints) as it is */
                break;
            }
        }
        double big = 0.0;
        for (int j = 0; j < 7; j++) big = fmax(big, fabs(dq[j]));
        if (big > 0.3)
            for (int j = 0; j < 7; j++) dq[j] *= 0.3 / big;
        for (int j = 0; j < 7; j++) {
            double raw = q[j] + dq[j];
            double cl = fmin(fmax(raw, lo[j]), hi[j]);
            if (cl != raw) at_limit = 1;
            q[j] = cl;
        }
    }
    PyObject *lq = list_of(q, 7);
    if (!lq) return NULL;
    return Py_BuildValue("NOd", lq, at_limit ? Py_True : Py_False, resid);
}

/* The links' bounding boxes for the clearance guard (PybulletRobot._link_boxes): each link's
 * collision geometry as a box (centre, half extents) in the frame of one joint (the frame after
 * its rotation; -1: the base; 7: fk()'s tool frame), set once from pybullet's own meshes (set_link_boxes). */
#define LB_MAX 16
static int LB_N = 0, LB_FRAME[LB_MAX], LB_HAS[LB_MAX];
static double LB_C[LB_MAX][3], LB_H[LB_MAX][3];

/* set_link_boxes(rows): one row a link, None (no geometry) or (frame, cx, cy, cz, hx, hy, hz). */
static PyObject *set_link_boxes(PyObject *self, PyObject *args) {
    PyObject *rows;
    if (!PyArg_ParseTuple(args, "O", &rows)) return NULL;
    PyObject *fast = PySequence_Fast(rows, "rows");
    if (!fast) return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (n > LB_MAX) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "set_link_boxes: at most 16 links");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *row = PySequence_Fast_GET_ITEM(fast, i);
        if (row == Py_None) { LB_HAS[i] = 0; continue; }
        double buf[7];
        if (read_doubles(row, buf, 7, "link box") < 0) { Py_DECREF(fast); LB_N = 0; return NULL; }
        int fr = (int)buf[0];
        if (fr < -1 || fr > 7) { Py_DECREF(fast); LB_N = 0; PyErr_SetString(PyExc_ValueError, "frame: -1 to 7"); return NULL; }
        LB_HAS[i] = 1;
        LB_FRAME[i] = fr;
        memcpy(LB_C[i], buf + 1, 3 * sizeof(double));
        memcpy(LB_H[i], buf + 4, 3 * sizeof(double));
    }
    Py_DECREF(fast);
    LB_N = (int)n;
    Py_RETURN_NONE;
}

/* link_boxes(q, base_p, base_r, pad) -> flat [lo x, y, z, hi x, y, z] a link, in set_link_boxes'
 * order: the box of the link's box in the world (centre R c + t, half extents |R| h) grown by pad;
 * a link without geometry gets an empty box (lower corner +1e9, upper -1e9: never near anything). */
static PyObject *py_link_boxes(PyObject *self, PyObject *args) {
    PyObject *oq, *obp, *obr;
    double pad;
    if (!PyArg_ParseTuple(args, "OOOd", &oq, &obp, &obr, &pad)) return NULL;
    if (!CHAIN_SET || !LB_N) {
        PyErr_SetString(PyExc_RuntimeError, "set_chain() and set_link_boxes() first");
        return NULL;
    }
    double q[7], bp[3], br[9];
    if (read_doubles(oq, q, 7, "q") < 0 || read_doubles(obp, bp, 3, "base_p") < 0 || read_doubles(obr, br, 9, "base_r") < 0)
        return NULL;
    /* the frames after each joint's rotation, and (7) the tool frame of fk() */
    double FP[8][3], FR[8][9];
    fk(q, bp, br, FP[7], FR[7], NULL, NULL, FP, FR);
    PyObject *out = PyList_New(6 * LB_N);
    if (!out) return NULL;
    for (int i = 0; i < LB_N; i++) {
        double v[6];
        if (!LB_HAS[i]) {
            for (int d = 0; d < 3; d++) { v[d] = 1e9; v[3 + d] = -1e9; }  /* empty: 2e9 from any box, itself too */
        } else {
            const double *R = LB_FRAME[i] < 0 ? br : FR[LB_FRAME[i]];
            const double *T = LB_FRAME[i] < 0 ? bp : FP[LB_FRAME[i]];
            for (int d = 0; d < 3; d++) {
                const double *row = R + 3 * d;
                double c = T[d] + row[0] * LB_C[i][0] + row[1] * LB_C[i][1] + row[2] * LB_C[i][2];
                double h = fabs(row[0]) * LB_H[i][0] + fabs(row[1]) * LB_H[i][1] + fabs(row[2]) * LB_H[i][2] + pad;
                v[d] = c - h;
                v[3 + d] = c + h;
            }
        }
        for (int d = 0; d < 6; d++) {
            PyObject *f = PyFloat_FromDouble(v[d]);
            if (!f) { Py_DECREF(out); return NULL; }
            PyList_SET_ITEM(out, 6 * i + d, f);
        }
    }
    return out;
}

/* box_near(a, b, reach, by_gap) -> [[i, j], ...]: the pairs of boxes, one of ``a`` and one of ``b``
 * (flat sequences of 6 floats a box: lower corner, upper corner), whose distance is at most
 * ``reach``; row-major (i, then j), or, with ``by_gap``, closest first (ties row-major). The
 * clearance guard's prefilter (PybulletRobot._arms_part): the distance is that of
 * robot._box_gaps, and only the pairs within ``reach`` are kept. */
#define BOX_MAX 64
static PyObject *py_box_near(PyObject *self, PyObject *args) {
    PyObject *oa, *ob;
    double reach;
    int by_gap;
    if (!PyArg_ParseTuple(args, "OOdp", &oa, &ob, &reach, &by_gap)) return NULL;
    PyObject *fa = PySequence_Fast(oa, "box_near: a"), *fb = NULL;
    if (!fa) return NULL;
    fb = PySequence_Fast(ob, "box_near: b");
    if (!fb) { Py_DECREF(fa); return NULL; }
    Py_ssize_t la = PySequence_Fast_GET_SIZE(fa), lb = PySequence_Fast_GET_SIZE(fb);
    if (la % 6 || lb % 6 || la / 6 > BOX_MAX || lb / 6 > BOX_MAX) {
        Py_DECREF(fa); Py_DECREF(fb);
        PyErr_SetString(PyExc_ValueError, "box_near: 6 floats a box, at most 64 boxes a side");
        return NULL;
    }
    double A[BOX_MAX * 6], B[BOX_MAX * 6];
    PyObject **ia = PySequence_Fast_ITEMS(fa), **ib = PySequence_Fast_ITEMS(fb);
    for (Py_ssize_t k = 0; k < la; k++) A[k] = PyFloat_AsDouble(ia[k]);
    for (Py_ssize_t k = 0; k < lb; k++) B[k] = PyFloat_AsDouble(ib[k]);
    Py_DECREF(fa); Py_DECREF(fb);
    if (PyErr_Occurred()) return NULL;
    int na = (int)(la / 6), nb = (int)(lb / 6), n = 0;
    static int pi[BOX_MAX * BOX_MAX], pj[BOX_MAX * BOX_MAX];
    static double pg[BOX_MAX * BOX_MAX];
    for (int i = 0; i < na; i++) {
        const double *a = A + 6 * i;
        for (int j = 0; j < nb; j++) {
            const double *b = B + 6 * j;
            double ss = 0.0;
            for (int d = 0; d < 3; d++) {
                double g = fmax(fmax(b[d] - a[3 + d], a[d] - b[3 + d]), 0.0);
                ss += g * g;
            }
            double gap = sqrt(ss);
            if (gap <= reach) { pi[n] = i; pj[n] = j; pg[n] = gap; n++; }
        }
    }
    if (by_gap) {  /* insertion sort, stable: few pairs */
        for (int x = 1; x < n; x++) {
            int i0 = pi[x], j0 = pj[x], y = x - 1;
            double g0 = pg[x];
            while (y >= 0 && pg[y] > g0) { pi[y + 1] = pi[y]; pj[y + 1] = pj[y]; pg[y + 1] = pg[y]; y--; }
            pi[y + 1] = i0; pj[y + 1] = j0; pg[y + 1] = g0;
        }
    }
    PyObject *out = PyList_New(n);
    if (!out) return NULL;
    for (int x = 0; x < n; x++) {
        PyObject *pair = Py_BuildValue("[ii]", pi[x], pj[x]);
        if (!pair) { Py_DECREF(out); return NULL; }
        PyList_SET_ITEM(out, x, pair);
    }
    return out;
}

static PyMethodDef METHODS[] = {
    {"set_chain", set_chain, METH_VARARGS, "set_chain(origins, tool_z, tool_yaw): the Panda chain's constants"},
    {"fk", py_fk, METH_VARARGS, "fk(q, base_p, base_r) -> (position [3], rotation row-major [9])"},
    {"dls", py_dls, METH_VARARGS,
     "dls(seed, pos, rot, base_p, base_r, lo, hi, rest, gain, iterations, lam2, tol_m, stall) -> (q, at_limit, resid)"},
    {"set_link_boxes", set_link_boxes, METH_VARARGS,
     "set_link_boxes(rows): each link's box, None or (frame, cx, cy, cz, hx, hy, hz) in a joint's frame"},
    {"link_boxes", py_link_boxes, METH_VARARGS,
     "link_boxes(q, base_p, base_r, pad) -> the links' world boxes, flat (6 floats a link)"},
    {"box_near", py_box_near, METH_VARARGS,
     "box_near(a, b, reach, by_gap) -> the [i, j] pairs of boxes (6 floats each, flat) at most reach apart"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef MODULE = {PyModuleDef_HEAD_INIT, "_pandakin", "Panda kinematics in C (subta_sim).", -1,
                                    METHODS};

PyMODINIT_FUNC PyInit__pandakin(void) { return PyModule_Create(&MODULE); }
