/* The GED kernel's small-graph path in C: an exact port of subta/scene/ged.py.
 *
 * It does what the pure-Python solver does for a call, step by step and in the same order,
 * so that it returns the same distance *and the same mapping* (every tie broken as there):
 *
 *   PreparedGraph.structure   -> structure()
 *   _Solver._embed            -> embed()        (the exact labelled embedding, the fast path)
 *   _Solver._isolated_assign  -> iso_assign()   (with _isolated_solve and _hungarian_max)
 *   _Solver._from_hint        -> from_hint()    (with _complete and _gain)
 *   _component_symmetry       -> symmetry()
 *   _Solver._small_search     -> small_search() (the plain enumeration up to 7 nodes)
 *   _Solver._value            -> value()
 *
 * Where the Python solver would go on to something not ported here (a component that does not
 * embed in a graph of more than 8 nodes, more than 7 non-isolated nodes that are not embedded,
 * the enumeration's visit budget), or where the input is not what is expected (an unknown label
 * or edge attribute, a self-loop, a graph over MAXN nodes), the functions return None and the
 * caller runs the Python solver from the start. tests/kernel/test_ged_fast.py holds the two
 * paths equal on random states of every task.
 *
 * Module functions (called from subta.scene.ged only):
 *   goal(l, edges) -> capsule | None (over MAXN nodes)
 *   solve_nx(node, adj, labels, attrs, goal, lab_sav, n_lab, se, n_attr, consts)
 *       -> None | (distance, phi, expanded, names, packed: int32 label ids, then i, j, attr per edge)
 *   solve_prepared(l, edges, goal, lab_sav, n_lab, se, n_attr, consts, hint)
 *       -> None | (distance, phi, expanded)
 *   enumerate(l, edges, goal, lab_sav, n_lab, se, n_attr, consts, phi, value, limit)
 *       -> None | (finished, phi, value, visits): the plain enumeration alone, for up to ENUM_NODES
 *       connected nodes, from the Python solver's incumbent (ged.py, _Solver._enumerate_large)
 *   max_matching(edges, max_states) -> None | weight: ged.py's _max_matching (the pair bound's
 *       matching programme), on a list of (u, v, w) with 0 <= u, v < MAXN, each pair once;
 *       OverflowError where its table is too small for a step (the caller falls back to Python)
 * consts = (full_n, full_e, part_n, node_del, node_ins, edge_del, edge_ins);
 * lab_sav / se: buffers of doubles, row-major n_lab x n_lab / n_attr x n_attr;
 * hint: a flat list [u0, v0, u1, v1, ...] (v = -2 for "deleted"), in the hint's order.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAXN 64
#define MAXE 1024
#define MAXLAB 64
#define FREE_ (-1)
#define DEL_ (-2)
#define EPS 1e-9
#define SMALL_NODES 7
#define SMALL_VISITS 3000
#define ENUM_NODES 24 /* the enumeration's most connected nodes (enumerate(): larger graphs) */

typedef struct {
    int n, ne;
    int l[MAXN];
    int os[MAXN + 1], oj[MAXE], ok[MAXE]; /* out lists: node i -> (oj, ok)[os[i]:os[i+1]], adjacency order */
    int is[MAXN + 1], ij[MAXE], ik[MAXE]; /* in lists, in edge order */
    int ei[MAXE], ej[MAXE], ek[MAXE];     /* edges in the graph's edge order */
} Graph;

typedef struct {
    Graph g;
    int *a2; /* n x n: attr id of edge (i, j) or -1 */
} Goal;

typedef struct {
    const double *ls; int n_lab;
    const double *se; int n_attr;
    double full_n, full_e, part_n, node_del, node_ins, edge_del, edge_ins;
} Tab;

#define LS(t, a, b) ((t)->ls[(a) * (t)->n_lab + (b)])
#define SE(t, a, b) ((t)->se[(a) * (t)->n_attr + (b)])

/* ------------------------------------------------------------------------------------------ */
/* building graphs                                                                             */

/* From edges (ei, ej, ek) in order: the out lists (grouped per source, in edge order, which is
 * the adjacency order) and in lists (per target, in edge order). */
static void build_lists(Graph *g) {
    int cnt_o[MAXN] = {0}, cnt_i[MAXN] = {0};
    for (int e = 0; e < g->ne; e++) { cnt_o[g->ei[e]]++; cnt_i[g->ej[e]]++; }
    g->os[0] = g->is[0] = 0;
    for (int i = 0; i < g->n; i++) { g->os[i + 1] = g->os[i] + cnt_o[i]; g->is[i + 1] = g->is[i] + cnt_i[i]; }
    int po[MAXN], pi[MAXN];
    for (int i = 0; i < g->n; i++) { po[i] = g->os[i]; pi[i] = g->is[i]; }
    for (int e = 0; e < g->ne; e++) {
        int i = g->ei[e], j = g->ej[e], k = g->ek[e];
        g->oj[po[i]] = j; g->ok[po[i]] = k; po[i]++;
        g->ij[pi[j]] = i; g->ik[pi[j]] = k; pi[j]++;
    }
}

static int as_int(PyObject *o, int *out) {
    long v = PyLong_AsLong(o);
    if (v == -1 && PyErr_Occurred()) return -1;
    *out = (int)v;
    return 0;
}

/* A PreparedGraph's lists: l (list of ints), out / inn (lists of lists of (j, k)), edges (dict
 * (i, j) -> k in its order). Returns 0, or 1 when it is too big for this path, -1 on an error. */
static int graph_from_prepared(PyObject *l, PyObject *edges, Graph *g) {
    if (!PyList_Check(l) || !PyDict_Check(edges)) { PyErr_SetString(PyExc_TypeError, "bad prepared graph"); return -1; }
    Py_ssize_t n = PyList_GET_SIZE(l), ne = PyDict_Size(edges);
    if (n > MAXN || ne > MAXE) return 1;
    g->n = (int)n; g->ne = (int)ne;
    for (Py_ssize_t i = 0; i < n; i++) if (as_int(PyList_GET_ITEM(l, i), &g->l[i])) return -1;
    Py_ssize_t pos = 0; PyObject *key, *val; int e = 0;
    while (PyDict_Next(edges, &pos, &key, &val)) {
        if (!PyTuple_Check(key) || PyTuple_GET_SIZE(key) != 2) { PyErr_SetString(PyExc_TypeError, "bad edge key"); return -1; }
        if (as_int(PyTuple_GET_ITEM(key, 0), &g->ei[e]) || as_int(PyTuple_GET_ITEM(key, 1), &g->ej[e]) ||
            as_int(val, &g->ek[e])) return -1;
        if (g->ei[e] < 0 || g->ei[e] >= n || g->ej[e] < 0 || g->ej[e] >= n) { PyErr_SetString(PyExc_ValueError, "bad edge"); return -1; }
        e++;
    }
    build_lists(g);
    return 0;
}

static PyObject *K_ORIENT, *K_SUPPORT, *K_ATTR;

/* A networkx DiGraph's _node and _adj dicts, with labels and attributes looked up in the
 * kernel's registries. Returns 0, 1 (not for this path: too big, a label or attribute not
 * registered yet, a self-loop, a missing field) or -1 on an error. names: a new list. */
/* Node key -> index: by identity first (networkx keeps the same key objects in _node and _adj
 * as a rule), else by equality through a dict built on first need. -1 and an error set, or -2
 * where the key is not a node. */
static int key_index(PyObject **keys, int n, PyObject *k, PyObject **index) {
    for (int i = 0; i < n; i++) if (keys[i] == k) return i;
    if (!*index) {
        *index = PyDict_New();
        if (!*index) return -1;
        for (int i = 0; i < n; i++) {
            PyObject *ix = PyLong_FromLong(i);
            if (!ix || PyDict_SetItem(*index, keys[i], ix) < 0) { Py_XDECREF(ix); return -1; }
            Py_DECREF(ix);
        }
    }
    PyObject *ix = PyDict_GetItemWithError(*index, k);
    if (!ix) return PyErr_Occurred() ? -1 : -2;
    int v;
    if (as_int(ix, &v)) return -1;
    return v;
}

/* A networkx DiGraph's _node and _adj dicts, with labels and attributes looked up in the
 * kernel's registries. Returns 0, 1 (not for this path: too big, a label or attribute not
 * registered yet, a self-loop, a missing field) or -1 on an error. names: a new list. */
static int graph_from_nx(PyObject *node, PyObject *adj, PyObject *labels, PyObject *attrs, Graph *g,
                         PyObject **names_out) {
    if (!PyDict_Check(node) || !PyDict_Check(adj) || !PyDict_Check(labels) || !PyDict_Check(attrs)) {
        PyErr_SetString(PyExc_TypeError, "solve_nx wants dicts");
        return -1;
    }
    Py_ssize_t n = PyDict_Size(node);
    if (n > MAXN) return 1;
    PyObject *names = PyList_New(n);
    if (!names) return -1;
    PyObject *index = NULL;
    PyObject *keys[MAXN];
    /* the (orientation, support) objects seen, with their label ids: most graphs have a few */
    PyObject *seen_o[8], *seen_s[8];
    int seen_id[8], nseen = 0;
    int rc = 1;
    Py_ssize_t pos = 0; PyObject *key, *val; int i = 0;
    g->n = (int)n; g->ne = 0;
    while (PyDict_Next(node, &pos, &key, &val)) {
        Py_INCREF(key);
        PyList_SET_ITEM(names, i, key);
        keys[i] = key;
        if (!PyDict_Check(val)) goto done;
        PyObject *o = PyDict_GetItemWithError(val, K_ORIENT);
        PyObject *s = o ? PyDict_GetItemWithError(val, K_SUPPORT) : NULL;
        if (!o || !s) { if (PyErr_Occurred()) rc = -1; goto done; }
        int found = -1;
        for (int q = 0; q < nseen; q++) if (seen_o[q] == o && seen_s[q] == s) { found = seen_id[q]; break; }
        if (found < 0) {
            PyObject *lab = PyTuple_Pack(2, o, s);
            if (!lab) { rc = -1; goto done; }
            PyObject *id = PyDict_GetItemWithError(labels, lab);
            Py_DECREF(lab);
            if (!id) { if (PyErr_Occurred()) rc = -1; goto done; }
            if (as_int(id, &found)) { rc = -1; goto done; }
            if (nseen < 8) { seen_o[nseen] = o; seen_s[nseen] = s; seen_id[nseen] = found; nseen++; }
        }
        g->l[i] = found;
        i++;
    }
    if (PyDict_Size(adj) != n) goto done;
    pos = 0;
    int e = 0;
    while (PyDict_Next(adj, &pos, &key, &val)) {
        int a = key_index(keys, (int)n, key, &index);
        if (a < 0) { if (a == -1) rc = -1; goto done; }
        if (!PyDict_Check(val)) goto done;
        Py_ssize_t p2 = 0; PyObject *b, *d;
        while (PyDict_Next(val, &p2, &b, &d)) {
            if (e >= MAXE) goto done;
            int bj = key_index(keys, (int)n, b, &index);
            if (bj < 0) { if (bj == -1) rc = -1; goto done; }
            if (bj == a || !PyDict_Check(d)) goto done; /* a self-loop: the Python path raises */
            PyObject *at = PyDict_GetItemWithError(d, K_ATTR);
            if (!at) { if (PyErr_Occurred()) rc = -1; goto done; }
            PyObject *id;
            if (PyTuple_CheckExact(at)) {
                id = PyDict_GetItemWithError(attrs, at);
            } else {
                PyObject *tup = PySequence_Tuple(at);
                if (!tup) { PyErr_Clear(); goto done; }
                id = PyDict_GetItemWithError(attrs, tup);
                Py_DECREF(tup);
            }
            if (!id) { if (PyErr_Occurred()) rc = -1; goto done; }
            g->ei[e] = a; g->ej[e] = bj;
            if (as_int(id, &g->ek[e])) { rc = -1; goto done; }
            e++;
        }
    }
    g->ne = e;
    build_lists(g);
    rc = 0;
done:
    Py_XDECREF(index);
    if (rc == 0) *names_out = names; else Py_DECREF(names);
    return rc;
}

/* ------------------------------------------------------------------------------------------ */
/* the solver                                                                                  */

typedef struct {
    const Graph *g1;
    const Goal *G2;
    const Tab *t;
    int order[MAXN], ns;
    int anc_x[MAXN], anc_a[MAXN], anc_f[MAXN]; /* anc_x = -1: a component's first node */
    int phi[MAXN];
    int used[MAXN];
    double val;
    long expanded;
} Solver;

static void structure(Solver *S) {
    const Graph *g = S->g1;
    int n = g->n, deg[MAXN], by[MAXN], seen[MAXN];
    for (int i = 0; i < n; i++) { deg[i] = (g->os[i + 1] - g->os[i]) + (g->is[i + 1] - g->is[i]); by[i] = i; seen[i] = 0; }
    /* sorted(range(n), key=deg, reverse=True): stable, highest degree first */
    for (int a = 1; a < n; a++) {
        int x = by[a], b = a - 1;
        while (b >= 0 && deg[by[b]] < deg[x]) { by[b + 1] = by[b]; b--; }
        by[b + 1] = x;
    }
    int buf[MAXN], bx[MAXN], ba[MAXN], bf[MAXN], cstart[MAXN], clen[MAXN], nc = 0, nb = 0;
    for (int s = 0; s < n; s++) {
        int start = by[s];
        if (seen[start] || !deg[start]) continue;
        seen[start] = 1;
        cstart[nc] = nb;
        buf[nb] = start; bx[nb] = -1; ba[nb] = 0; bf[nb] = 0; nb++;
        for (int k = cstart[nc]; k < nb; k++) {
            int x = buf[k];
            for (int p = g->os[x]; p < g->os[x + 1]; p++) {
                int y = g->oj[p];
                if (!seen[y]) { seen[y] = 1; buf[nb] = y; bx[nb] = x; ba[nb] = g->ok[p]; bf[nb] = 1; nb++; }
            }
            for (int p = g->is[x]; p < g->is[x + 1]; p++) {
                int y = g->ij[p];
                if (!seen[y]) { seen[y] = 1; buf[nb] = y; bx[nb] = x; ba[nb] = g->ik[p]; bf[nb] = 0; nb++; }
            }
        }
        clen[nc] = nb - cstart[nc];
        nc++;
    }
    /* comps.sort(key=-len): stable, largest first */
    int co[MAXN];
    for (int c = 0; c < nc; c++) co[c] = c;
    for (int a = 1; a < nc; a++) {
        int x = co[a], b = a - 1;
        while (b >= 0 && clen[co[b]] < clen[x]) { co[b + 1] = co[b]; b--; }
        co[b + 1] = x;
    }
    int k = 0;
    for (int c = 0; c < nc; c++) {
        int cc = co[c];
        for (int q = 0; q < clen[cc]; q++) {
            int z = cstart[cc] + q;
            S->order[k] = buf[z]; S->anc_x[k] = bx[z]; S->anc_a[k] = ba[z]; S->anc_f[k] = bf[z];
            k++;
        }
    }
    S->ns = k;
    for (int i = 0; i < n; i++) if (!deg[i]) S->order[k++] = i;
}

/* _hungarian_max on an n x m matrix (n <= m), row-major; col[i] = row i's column. */
static double hungarian_max(const double *w, int n, int m, int *col) {
    if (n == 0) return 0.0;
    double u[MAXN + 1], v[MAXN + 1], minv[MAXN + 1];
    int p[MAXN + 1], way[MAXN + 1], usedc[MAXN + 1];
    for (int j = 0; j <= m; j++) { v[j] = 0.0; p[j] = 0; way[j] = 0; }
    for (int i = 0; i <= n; i++) u[i] = 0.0;
    for (int i = 1; i <= n; i++) {
        p[0] = i;
        int j0 = 0;
        for (int j = 0; j <= m; j++) { minv[j] = INFINITY; usedc[j] = 0; }
        for (;;) {
            usedc[j0] = 1;
            int i0 = p[j0];
            double delta = INFINITY;
            int j1 = 0;
            const double *row = w + (size_t)(i0 - 1) * m;
            for (int j = 1; j <= m; j++) {
                if (!usedc[j]) {
                    double cur = -row[j - 1] - u[i0] - v[j];
                    if (cur < minv[j]) { minv[j] = cur; way[j] = j0; }
                    if (minv[j] < delta) { delta = minv[j]; j1 = j; }
                }
            }
            for (int j = 0; j <= m; j++) {
                if (usedc[j]) { u[p[j]] += delta; v[j] -= delta; }
                else minv[j] -= delta;
            }
            j0 = j1;
            if (p[j0] == 0) break;
        }
        for (;;) {
            int j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if (j0 == 0) break;
        }
    }
    for (int i = 0; i < n; i++) col[i] = 0;
    for (int j = 1; j <= m; j++) if (p[j]) col[p[j] - 1] = j - 1;
    double s = 0.0;
    for (int i = 0; i < n; i++) s += w[(size_t)i * m + col[i]];
    return s;
}

/* _isolated_solve(rows, cols): value, and pairs (row pos, col pos) with a positive saving. */
static double iso_solve(const Tab *t, const int *rows, int nr, const int *cols, int nc, int *pr, int *pc, int *np) {
    double val = 0.0;
    int npairs = 0;
    /* by label: the column positions in order; a row takes the last one of its label */
    int top[MAXLAB], nxt[MAXN];
    for (int a = 0; a < t->n_lab; a++) top[a] = -1;
    for (int k = 0; k < nc; k++) { nxt[k] = top[cols[k]]; top[cols[k]] = k; }
    int taken[MAXN] = {0}, rest_r[MAXN], rest_c[MAXN], nrr = 0, nrc = 0;
    for (int k = 0; k < nr; k++) {
        int lab = rows[k];
        int c = top[lab];
        if (c >= 0) {
            top[lab] = nxt[c];
            taken[c] = 1;
            if (pr) { pr[npairs] = k; pc[npairs] = c; }
            npairs++;
            val += t->full_n;
        } else {
            rest_r[nrr++] = k;
        }
    }
    for (int k = 0; k < nc; k++) if (!taken[k]) rest_c[nrc++] = k;
    if (nrr && nrc) {
        double w[MAXN * MAXN];
        int flip = nrr > nrc;
        int rn = flip ? nrc : nrr, cm = flip ? nrr : nrc;
        for (int r = 0; r < nrr; r++)
            for (int c = 0; c < nrc; c++) {
                double x = LS(t, rows[rest_r[r]], cols[rest_c[c]]);
                x = x > 0.0 ? x : 0.0;
                if (flip) w[c * cm + r] = x; else w[r * cm + c] = x;
            }
        int col[MAXN];
        val += hungarian_max(w, rn, cm, col);
        for (int i = 0; i < rn; i++) {
            int j = col[i];
            int r = flip ? rest_r[j] : rest_r[i], c = flip ? rest_c[i] : rest_c[j];
            if (LS(t, rows[r], cols[c]) > EPS) {
                if (pr) { pr[npairs] = r; pc[npairs] = c; }
                npairs++;
            }
        }
    }
    if (np) *np = npairs;
    return val;
}

static double iso_assign(Solver *S, int *phi, int *used, const int *rest, int nrest) {
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    for (int k = 0; k < nrest; k++) phi[rest[k]] = DEL_;
    int freev[MAXN], nf = 0;
    for (int v = 0; v < g2->n; v++) if (!used[v]) freev[nf++] = v;
    if (!nrest || !nf) return 0.0;
    int rows[MAXN], cols[MAXN], pr[MAXN], pc[MAXN], np;
    for (int k = 0; k < nrest; k++) rows[k] = g1->l[rest[k]];
    for (int k = 0; k < nf; k++) cols[k] = g2->l[freev[k]];
    double val = iso_solve(S->t, rows, nrest, cols, nf, pr, pc, &np);
    for (int q = 0; q < np; q++) { phi[rest[pr[q]]] = freev[pc[q]]; used[freev[pc[q]]] = 1; }
    return val;
}

static double value(const Solver *S, const int *phi) {
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    const Tab *t = S->t;
    const int *a2 = S->G2->a2;
    int n2 = g2->n;
    double val = 0.0;
    for (int u = 0; u < g1->n; u++) if (phi[u] >= 0) val += LS(t, g1->l[u], g2->l[phi[u]]);
    for (int e = 0; e < g1->ne; e++) {
        int vi = phi[g1->ei[e]], vj = phi[g1->ej[e]];
        if (vi >= 0 && vj >= 0) {
            int b = a2[vi * n2 + vj];
            if (b >= 0) val += SE(t, g1->ek[e], b);
        }
    }
    return val;
}

static double gain(const Solver *S, const int *phi, int u, int v) {
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    const Tab *t = S->t;
    const int *a2 = S->G2->a2;
    int n2 = g2->n;
    double g = LS(t, g1->l[u], g2->l[v]);
    for (int p = g1->os[u]; p < g1->os[u + 1]; p++) {
        int pj = phi[g1->oj[p]];
        if (pj >= 0) { int b = a2[v * n2 + pj]; if (b >= 0) g += SE(t, g1->ok[p], b); }
    }
    for (int p = g1->is[u]; p < g1->is[u + 1]; p++) {
        int pj = phi[g1->ij[p]];
        if (pj >= 0) { int b = a2[pj * n2 + v]; if (b >= 0) g += SE(t, g1->ik[p], b); }
    }
    return g;
}

/* _Solver._embed: 0 = not proven, 1 = proven, 2 = not for this path. */
static int embed(Solver *S) {
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    const int *a2 = S->G2->a2;
    const Tab *t = S->t;
    int n1 = g1->n, n2 = g2->n, ns = S->ns;
    int *phi = S->phi, *used = S->used;
    for (int u = 0; u < n1; u++) phi[u] = FREE_;
    for (int v = 0; v < n2; v++) used[v] = 0;
    int failed[MAXN], nfailed = 0;
    int bscale = ns > SMALL_NODES ? 16 : 4;
    int cand[MAXN][MAXN], clen[MAXN], have[MAXN], ptr[MAXN];
    int start = 0;
    while (start < ns) {
        int end = start + 1;
        while (end < ns && S->anc_x[end] >= 0) end++;
        for (int q = 0; q < end - start; q++) { have[q] = 0; ptr[q] = 0; }
        int pos = start, steps = 0, budget = bscale * (end - start) + 2 * bscale;
        while (start <= pos && pos < end) {
            int u = S->order[pos], q = pos - start, k;
            if (!have[q]) {
                int nl = 0;
                if (S->anc_x[pos] < 0) {
                    for (int v = 0; v < n2; v++) if (g2->l[v] == g1->l[u]) cand[q][nl++] = v;
                } else {
                    int x = phi[S->anc_x[pos]], a = S->anc_a[pos];
                    if (x >= 0) {
                        if (S->anc_f[pos]) {
                            for (int p = g2->os[x]; p < g2->os[x + 1]; p++) if (g2->ok[p] == a) cand[q][nl++] = g2->oj[p];
                        } else {
                            for (int p = g2->is[x]; p < g2->is[x + 1]; p++) if (g2->ik[p] == a) cand[q][nl++] = g2->ij[p];
                        }
                    }
                }
                clen[q] = nl; have[q] = 1; k = 0;
            } else {
                k = ptr[q];
                int v = phi[u];
                if (v >= 0) { used[v] = 0; phi[u] = FREE_; }
            }
            int lu = g1->l[u], found = -1, nl = clen[q];
            while (k < nl) {
                int w = cand[q][k];
                k++; steps++;
                if (used[w] || g2->l[w] != lu) continue;
                int ok = 1;
                for (int p = g1->os[u]; p < g1->os[u + 1] && ok; p++) {
                    int pj = phi[g1->oj[p]];
                    if (pj >= 0 && a2[w * n2 + pj] != g1->ok[p]) ok = 0;
                }
                for (int p = g1->is[u]; p < g1->is[u + 1] && ok; p++) {
                    int pj = phi[g1->ij[p]];
                    if (pj >= 0 && a2[pj * n2 + w] != g1->ik[p]) ok = 0;
                }
                if (ok) { found = w; break; }
            }
            if (found < 0) {
                have[q] = 0;
                pos--;
                if (steps > budget) break;
                continue;
            }
            ptr[q] = k;
            phi[u] = found;
            used[found] = 1;
            pos++;
        }
        if (pos < end) {
            for (int z = start; z < end; z++) {
                int u = S->order[z], v = phi[u];
                if (v >= 0) used[v] = 0;
                phi[u] = FREE_;
                failed[nfailed++] = u;
            }
        }
        start = end;
    }
    if (nfailed) {
        if (n1 > 8) return 2;
        for (int z = 0; z < nfailed; z++) phi[failed[z]] = DEL_;
        iso_assign(S, phi, used, S->order + ns, n1 - ns);
        S->val = value(S, phi);
        return 0;
    }
    double val = ns * t->full_n + g1->ne * t->full_e;
    if (ns < n1) val += iso_assign(S, phi, used, S->order + ns, n1 - ns);
    S->val = val;
    if (val >= n1 * t->full_n + g1->ne * t->full_e - EPS) return 1;
    int c2[MAXLAB] = {0};
    for (int v = 0; v < n2; v++) c2[g2->l[v]]++;
    int m = 0;
    for (int u = 0; u < n1; u++) { int lab = g1->l[u]; if (c2[lab]) { m++; c2[lab]--; } }
    int k = n1 < n2 ? n1 : n2;
    double ub = m * t->full_n + (k - m) * t->part_n + g1->ne * t->full_e;
    return val >= ub - EPS;
}

static void from_hint(Solver *S, const int *hu, const int *hv, int nh, int *phi) {
    const Graph *g1 = S->g1;
    int n1 = g1->n, n2 = S->G2->g.n, used[MAXN];
    for (int u = 0; u < n1; u++) phi[u] = FREE_;
    for (int v = 0; v < n2; v++) used[v] = 0;
    for (int q = 0; q < nh; q++) {
        int u = hu[q], v = hv[q];
        if (v == DEL_) phi[u] = DEL_;
        else if (v >= 0 && v < n2 && !used[v]) { phi[u] = v; used[v] = 1; }
    }
    /* _complete over the non-isolated nodes in search order */
    for (int z = 0; z < S->ns; z++) {
        int u = S->order[z];
        if (phi[u] != FREE_) continue;
        int best = DEL_;
        double bv = EPS;
        for (int v = 0; v < n2; v++) {
            if (!used[v]) {
                double g = gain(S, phi, u, v);
                if (g > bv) { best = v; bv = g; }
            }
        }
        phi[u] = best;
        if (best >= 0) used[best] = 1;
    }
    int rest[MAXN], nr = 0;
    for (int z = S->ns; z < n1; z++) if (phi[S->order[z]] == FREE_) rest[nr++] = S->order[z];
    iso_assign(S, phi, used, rest, nr);
}

/* _component_symmetry (components of up to 5 nodes): sym[root] = the latest earlier root of an
 * isomorphic component (first node to first node), else -1. */
static void symmetry(const Solver *S, int *sym) {
    const Graph *g = S->g1;
    int n = g->n, ns = S->ns;
    for (int u = 0; u < n; u++) sym[u] = -1;
    int cs[MAXN], ce[MAXN], nc = 0;
    for (int k = 0; k < ns; k++) if (S->anc_x[k] < 0) cs[nc++] = k;
    if (nc < 2) return;
    for (int c = 0; c < nc; c++) ce[c] = c + 1 < nc ? cs[c + 1] : ns;
    /* canonical code per component: the smallest (labels in sequence, sorted (pos i, pos j, attr))
     * over the orders that keep its first node first */
    int code[MAXN][5 + 3 * 40], clen[MAXN], ok[MAXN];
    for (int c = 0; c < nc; c++) {
        int size = ce[c] - cs[c];
        ok[c] = 0;
        if (size > 5) continue;
        int nodes[5], inpos[MAXN];
        for (int q = 0; q < size; q++) nodes[q] = S->order[cs[c] + q];
        for (int u = 0; u < n; u++) inpos[u] = -1;
        int ecount = 0;
        for (int e = 0; e < g->ne; e++) {
            int in_i = 0, in_j = 0;
            for (int q = 0; q < size; q++) { if (nodes[q] == g->ei[e]) in_i = 1; if (nodes[q] == g->ej[e]) in_j = 1; }
            if (in_i && in_j) ecount++;
        }
        if (ecount > 40) continue;
        int len = size + 3 * ecount, best[5 + 3 * 40], have = 0;
        int perm[5], rest[4], nrest = size - 1;
        for (int q = 0; q < nrest; q++) rest[q] = nodes[q + 1];
        /* every order of the other nodes (the it-th permutation by its factorial digits) */
        int total = 1;
        for (int q = 2; q <= nrest; q++) total *= q;
        for (int it = 0; it < total; it++) {
            int pool[4], np = nrest, r = it;
            for (int q = 0; q < nrest; q++) pool[q] = rest[q];
            perm[0] = nodes[0];
            for (int q = 0; q < nrest; q++) {
                int f = 1;
                for (int z = 2; z <= nrest - 1 - q; z++) f *= z;
                int pick = r / f;
                r %= f;
                perm[q + 1] = pool[pick];
                for (int z = pick; z < np - 1; z++) pool[z] = pool[z + 1];
                np--;
            }
            for (int q = 0; q < size; q++) inpos[perm[q]] = q;
            int cur[5 + 3 * 40], m = 0;
            for (int q = 0; q < size; q++) cur[m++] = g->l[perm[q]];
            int tri[40][3], nt = 0;
            for (int e = 0; e < g->ne; e++) {
                int pi = inpos[g->ei[e]], pj = inpos[g->ej[e]];
                if (pi >= 0 && pj >= 0) { tri[nt][0] = pi; tri[nt][1] = pj; tri[nt][2] = g->ek[e]; nt++; }
            }
            /* sort the triples */
            for (int a = 1; a < nt; a++) {
                int x0 = tri[a][0], x1 = tri[a][1], x2 = tri[a][2], b = a - 1;
                while (b >= 0 && (tri[b][0] > x0 || (tri[b][0] == x0 && (tri[b][1] > x1 || (tri[b][1] == x1 && tri[b][2] > x2))))) {
                    tri[b + 1][0] = tri[b][0]; tri[b + 1][1] = tri[b][1]; tri[b + 1][2] = tri[b][2]; b--;
                }
                tri[b + 1][0] = x0; tri[b + 1][1] = x1; tri[b + 1][2] = x2;
            }
            for (int a = 0; a < nt; a++) { cur[m++] = tri[a][0]; cur[m++] = tri[a][1]; cur[m++] = tri[a][2]; }
            for (int q = 0; q < size; q++) inpos[perm[q]] = -1;
            int less = !have;
            if (have) {
                for (int z = 0; z < len; z++) {
                    if (cur[z] != best[z]) { less = cur[z] < best[z]; break; }
                }
            }
            if (less) { memcpy(best, cur, sizeof(int) * (size_t)len); have = 1; }
        }
        memcpy(code[c], best, sizeof(int) * (size_t)len);
        clen[c] = len;
        ok[c] = 1;
        /* the latest earlier component with the same code (same size, labels and edges) */
        for (int d = c - 1; d >= 0; d--) {
            if (!ok[d] || clen[d] != len || ce[d] - cs[d] != size) continue;
            if (memcmp(code[d], code[c], sizeof(int) * (size_t)len) == 0) {
                sym[nodes[0]] = S->order[cs[d]];
                break;
            }
        }
    }
}

typedef struct {
    Solver *S;
    int seq[MAXN], iso[MAXN], niso, iso_l[MAXN];
    /* the edges decided at depth k join seq[k] to earlier nodes: at most two per earlier node */
    int back_j[ENUM_NODES][2 * ENUM_NODES], back_a[ENUM_NODES][2 * ENUM_NODES], back_o[ENUM_NODES][2 * ENUM_NODES];
    int nback[ENUM_NODES];
    double rest_e[ENUM_NODES + 1];
    int c1s[ENUM_NODES + 1][MAXLAB];
    int rem[ENUM_NODES + 1];
    long limit;
    int c2f[MAXLAB];
    int sym[MAXN];
    int phi[MAXN], used[MAXN];
    double best;
    int best_phi[MAXN], have_best;
    long visits;
    int over;
} Small;

static double iso_value(Small *Z) {
    if (!Z->niso) return 0.0;
    const Solver *S = Z->S;
    const Graph *g2 = &S->G2->g;
    int cols[MAXN], nf = 0;
    for (int x = 0; x < g2->n; x++) if (!Z->used[x]) cols[nf++] = g2->l[x];
    if (!nf) return 0.0;
    return iso_solve(S->t, Z->iso_l, Z->niso, cols, nf, NULL, NULL, NULL);
}

static double node_ub(const Small *Z, int k, int free_n) {
    const Tab *t = Z->S->t;
    int m = 0;
    for (int lab = 0; lab < t->n_lab; lab++) {
        int cnt = Z->c1s[k][lab];
        if (!cnt) continue;
        int c = Z->c2f[lab];
        m += cnt < c ? cnt : c;
    }
    int q = Z->rem[k] < free_n ? Z->rem[k] : free_n;
    return m * t->full_n + (q - m) * t->part_n;
}

static void rec(Small *Z, int k, double cur, int free_n) {
    Z->visits++;
    if (Z->visits > Z->limit) { Z->over = 1; return; }
    const Solver *S = Z->S;
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    const Tab *t = S->t;
    const int *a2 = S->G2->a2;
    int n2 = g2->n, ns = S->ns;
    int u = Z->seq[k];
    int a0 = Z->sym[u];
    int lo = a0 < 0 ? -1 : Z->phi[a0];
    double gg[MAXN];
    int gv[MAXN], ng = 0;
    if (lo != DEL_) {
        int lu = g1->l[u];
        for (int v = 0; v < n2; v++) {
            if (Z->used[v] || v <= lo) continue;
            double g = LS(t, lu, g2->l[v]);
            for (int q = 0; q < Z->nback[k]; q++) {
                int pj = Z->phi[Z->back_j[k][q]];
                if (pj >= 0) {
                    int b = Z->back_o[k][q] ? a2[v * n2 + pj] : a2[pj * n2 + v];
                    if (b >= 0) g += SE(t, Z->back_a[k][q], b);
                }
            }
            /* insert in (-gain, v) order; v rises, so ties stay behind */
            int b = ng - 1;
            while (b >= 0 && gg[b] < g) { gg[b + 1] = gg[b]; gv[b + 1] = gv[b]; b--; }
            gg[b + 1] = g; gv[b + 1] = v;
            ng++;
        }
    }
    int k1 = k + 1;
    double best = Z->best;
    if (k1 == ns) {
        for (int q = 0; q < ng; q++) {
            double g = gg[q], val;
            int v = gv[q];
            if (Z->niso) {
                Z->used[v] = 1;
                val = cur + g + iso_value(Z);
                Z->used[v] = 0;
            } else {
                val = cur + g;
            }
            if (val > best + EPS) {
                Z->phi[u] = v;
                best = Z->best = val;
                memcpy(Z->best_phi, Z->phi, sizeof(int) * (size_t)g1->n);
                Z->have_best = 1;
                Z->phi[u] = FREE_;
            }
        }
        double val = cur + iso_value(Z);
        if (val > best + EPS) {
            Z->phi[u] = DEL_;
            Z->best = val;
            memcpy(Z->best_phi, Z->phi, sizeof(int) * (size_t)g1->n);
            Z->have_best = 1;
            Z->phi[u] = FREE_;
        }
        return;
    }
    double ub = node_ub(Z, k1, free_n) + Z->rest_e[k1];
    for (int q = 0; q < ng; q++) {
        double g = gg[q];
        int v = gv[q];
        if (cur + g + ub <= Z->best + EPS) break;
        Z->phi[u] = v;
        Z->used[v] = 1;
        int lab = g2->l[v];
        Z->c2f[lab]--;
        rec(Z, k1, cur + g, free_n - 1);
        Z->c2f[lab]++;
        Z->used[v] = 0;
        if (Z->over) { Z->phi[u] = FREE_; return; }
    }
    if (cur + ub > Z->best + EPS) {
        Z->phi[u] = DEL_;
        rec(Z, k1, cur, free_n);
    }
    Z->phi[u] = FREE_;
}

/* _Solver._small_search with a budget of ``limit`` visits: 1 = finished, 0 = over the budget.
 * S->phi and S->val are updated when it found better, also when it ran over (as in Python,
 * where the search then goes on from that incumbent). */
static int small_search(Solver *S, long limit) {
    const Graph *g1 = S->g1, *g2 = &S->G2->g;
    const Tab *t = S->t;
    int ns = S->ns, n1 = g1->n, n2 = g2->n;
    Small small_state;
    Small *Z = &small_state;
    Z->S = S;
    Z->limit = limit;
    for (int k = 0; k < ns; k++) Z->seq[k] = S->order[k];
    Z->niso = n1 - ns;
    for (int k = 0; k < Z->niso; k++) { Z->iso[k] = S->order[ns + k]; Z->iso_l[k] = g1->l[Z->iso[k]]; }
    int at[MAXN];
    for (int u = 0; u < n1; u++) at[u] = -1;
    for (int k = 0; k < ns; k++) at[Z->seq[k]] = k;
    for (int k = 0; k <= ns; k++) Z->rest_e[k] = 0.0;
    for (int k = 0; k < ns; k++) Z->nback[k] = 0;
    /* mx[a]: a current attribute's best saving against any goal edge's attribute */
    int gat[MAXE], ngat = 0;
    for (int e = 0; e < g2->ne; e++) {
        int b = g2->ek[e], seen = 0;
        for (int z = 0; z < ngat; z++) if (gat[z] == b) { seen = 1; break; }
        if (!seen) gat[ngat++] = b;
    }
    for (int e = 0; e < g1->ne; e++) {
        int i = g1->ei[e], j = g1->ej[e], a = g1->ek[e], ki = at[i], kj = at[j];
        if (ki < kj) { int q = Z->nback[kj]++; Z->back_j[kj][q] = i; Z->back_a[kj][q] = a; Z->back_o[kj][q] = 0; }
        else { int q = Z->nback[ki]++; Z->back_j[ki][q] = j; Z->back_a[ki][q] = a; Z->back_o[ki][q] = 1; }
        double m = 0.0;
        int have = 0;
        for (int z = 0; z < ngat; z++) {
            double x = SE(t, a, gat[z]);
            if (!have || x > m) { m = x; have = 1; }
        }
        Z->rest_e[ki > kj ? ki : kj] += m;
    }
    for (int k = ns - 1; k >= 0; k--) Z->rest_e[k] += Z->rest_e[k + 1];
    for (int lab = 0; lab < t->n_lab; lab++) Z->c1s[ns][lab] = 0;
    for (int q = 0; q < Z->niso; q++) Z->c1s[ns][Z->iso_l[q]]++;
    for (int k = ns - 1; k >= 0; k--) {
        memcpy(Z->c1s[k], Z->c1s[k + 1], sizeof(int) * (size_t)t->n_lab);
        Z->c1s[k][g1->l[Z->seq[k]]]++;
    }
    for (int k = 0; k <= ns; k++) Z->rem[k] = ns - k + Z->niso;
    for (int lab = 0; lab < t->n_lab; lab++) Z->c2f[lab] = 0;
    for (int v = 0; v < n2; v++) Z->c2f[g2->l[v]]++;
    symmetry(S, Z->sym);
    for (int u = 0; u < n1; u++) Z->phi[u] = FREE_;
    for (int v = 0; v < n2; v++) Z->used[v] = 0;
    Z->best = S->val;
    Z->have_best = 0;
    Z->visits = 0;
    Z->over = 0;
    if (ns == 0 || node_ub(Z, 0, n2) + Z->rest_e[0] > S->val + EPS) {
        if (ns == 0) {
            double val = iso_value(Z);
            if (val > Z->best + EPS) { Z->best = val; memcpy(Z->best_phi, Z->phi, sizeof(int) * (size_t)n1); Z->have_best = 1; }
        } else {
            rec(Z, 0, 0.0, n2);
        }
    }
    S->expanded += Z->visits;
    int done = !Z->over;
    if (Z->have_best) {
        int used2[MAXN];
        for (int v = 0; v < n2; v++) used2[v] = 0;
        for (int u = 0; u < n1; u++) if (Z->best_phi[u] >= 0) used2[Z->best_phi[u]] = 1;
        iso_assign(S, Z->best_phi, used2, Z->iso, Z->niso);
        memcpy(S->phi, Z->best_phi, sizeof(int) * (size_t)n1);
        S->val = value(S, S->phi);
    }
    return done;
}

/* Whether every label and attribute id of both graphs has a row in the cost tables (the tables
 * were built before an id was registered: the Python path takes the call). */
static int ids_in_tables(const Solver *S) {
    const Graph *gs[2] = {S->g1, &S->G2->g};
    for (int z = 0; z < 2; z++) {
        for (int u = 0; u < gs[z]->n; u++) if (gs[z]->l[u] < 0 || gs[z]->l[u] >= S->t->n_lab) return 0;
        for (int e = 0; e < gs[z]->ne; e++) if (gs[z]->ek[e] < 0 || gs[z]->ek[e] >= S->t->n_attr) return 0;
    }
    return 1;
}

/* _Solver.solve without the parts not ported: 1 = solved, 0 = not for this path. */
static int solve(Solver *S, const int *hu, const int *hv, int nh) {
    if (!ids_in_tables(S)) return 0;
    structure(S);
    S->expanded = 0;
    int r = embed(S);
    if (r == 2) return 0;
    int proven = r == 1;
    if (!proven && nh > 0) {
        int h[MAXN];
        from_hint(S, hu, hv, nh, h);
        double hvv = value(S, h);
        if (hvv > S->val + EPS) { memcpy(S->phi, h, sizeof(int) * (size_t)S->g1->n); S->val = hvv; }
    }
    if (!proven) {
        if (S->ns > SMALL_NODES) return 0;
        if (!small_search(S, SMALL_VISITS)) return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------------------------------ */
/* Python glue                                                                                 */

static void goal_free(PyObject *cap) {
    Goal *G = (Goal *)PyCapsule_GetPointer(cap, "subta.ged.goal");
    if (G) { free(G->a2); free(G); }
}

static PyObject *py_goal(PyObject *self, PyObject *args) {
    PyObject *l, *edges;
    if (!PyArg_ParseTuple(args, "OO", &l, &edges)) return NULL;
    Goal *G = (Goal *)calloc(1, sizeof(Goal));
    if (!G) return PyErr_NoMemory();
    int r = graph_from_prepared(l, edges, &G->g);
    if (r != 0) { free(G); if (r < 0) return NULL; Py_RETURN_NONE; }
    int n = G->g.n;
    G->a2 = (int *)malloc(sizeof(int) * (size_t)(n * n > 0 ? n * n : 1));
    if (!G->a2) { free(G); return PyErr_NoMemory(); }
    for (int z = 0; z < n * n; z++) G->a2[z] = -1;
    for (int e = 0; e < G->g.ne; e++) G->a2[G->g.ei[e] * n + G->g.ej[e]] = G->g.ek[e];
    PyObject *cap = PyCapsule_New(G, "subta.ged.goal", goal_free);
    if (!cap) { free(G->a2); free(G); }
    return cap;
}

static int parse_tab(PyObject *ls, int n_lab, PyObject *se, int n_attr, PyObject *consts, Tab *t,
                     Py_buffer *b1, Py_buffer *b2) {
    if (PyObject_GetBuffer(ls, b1, PyBUF_SIMPLE) < 0) return -1;
    if (PyObject_GetBuffer(se, b2, PyBUF_SIMPLE) < 0) { PyBuffer_Release(b1); return -1; }
    if (b1->len < (Py_ssize_t)sizeof(double) * n_lab * n_lab || b2->len < (Py_ssize_t)sizeof(double) * n_attr * n_attr ||
        n_lab > MAXLAB) {
        PyBuffer_Release(b1); PyBuffer_Release(b2);
        PyErr_SetString(PyExc_ValueError, "cost tables too small");
        return -1;
    }
    t->ls = (const double *)b1->buf; t->n_lab = n_lab;
    t->se = (const double *)b2->buf; t->n_attr = n_attr;
    if (!PyArg_ParseTuple(consts, "ddddddd", &t->full_n, &t->full_e, &t->part_n, &t->node_del, &t->node_ins,
                          &t->edge_del, &t->edge_ins)) {
        PyBuffer_Release(b1); PyBuffer_Release(b2);
        return -1;
    }
    return 0;
}

static PyObject *phi_list(const int *phi, int n) {
    PyObject *out = PyList_New(n);
    if (!out) return NULL;
    for (int u = 0; u < n; u++) {
        PyObject *x = PyLong_FromLong(phi[u]);
        if (!x) { Py_DECREF(out); return NULL; }
        PyList_SET_ITEM(out, u, x);
    }
    return out;
}

static double distance_of(const Solver *S) {
    const Tab *t = S->t;
    double c = t->node_del * S->g1->n + t->node_ins * S->G2->g.n + t->edge_del * S->g1->ne + t->edge_ins * S->G2->g.ne;
    return c - S->val;
}

static PyObject *py_solve_nx(PyObject *self, PyObject *args) {
    PyObject *node, *adj, *labels, *attrs, *cap, *ls, *se, *consts;
    int n_lab, n_attr;
    if (!PyArg_ParseTuple(args, "OOOOOOiOiO", &node, &adj, &labels, &attrs, &cap, &ls, &n_lab, &se, &n_attr, &consts))
        return NULL;
    Goal *G = (Goal *)PyCapsule_GetPointer(cap, "subta.ged.goal");
    if (!G) return NULL;
    Graph g;
    PyObject *names = NULL;
    int r = graph_from_nx(node, adj, labels, attrs, &g, &names);
    if (r < 0) return NULL;
    if (r > 0) Py_RETURN_NONE;
    Tab t; Py_buffer b1, b2;
    if (parse_tab(ls, n_lab, se, n_attr, consts, &t, &b1, &b2) < 0) { Py_DECREF(names); return NULL; }
    Solver S;
    S.g1 = &g; S.G2 = G; S.t = &t;
    int ok = solve(&S, NULL, NULL, 0);
    PyBuffer_Release(&b1); PyBuffer_Release(&b2);
    if (!ok) { Py_DECREF(names); Py_RETURN_NONE; }
    PyObject *phi = phi_list(S.phi, g.n);
    /* the current graph as taken, for the result's edit path: int32 label ids, then (i, j, attr) per edge */
    PyObject *packed = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)sizeof(int) * (g.n + 3 * g.ne));
    if (!phi || !packed) { Py_XDECREF(phi); Py_XDECREF(packed); Py_DECREF(names); return NULL; }
    int *w = (int *)PyBytes_AS_STRING(packed);
    for (int u = 0; u < g.n; u++) *w++ = g.l[u];
    for (int e = 0; e < g.ne; e++) { *w++ = g.ei[e]; *w++ = g.ej[e]; *w++ = g.ek[e]; }
    return Py_BuildValue("(dNlNN)", distance_of(&S), phi, S.expanded, names, packed);
}

/* The goal from its capsule and the current graph from a PreparedGraph's lists: -1 with a Python
 * error set, 1 where the graph is not for this path (graph_from_prepared), 0 when both are read. */
static int goal_and_graph(PyObject *cap, PyObject *l, PyObject *edges, Goal **G, Graph *g) {
    *G = (Goal *)PyCapsule_GetPointer(cap, "subta.ged.goal");
    if (!*G) return -1;
    return graph_from_prepared(l, edges, g);
}

static PyObject *py_solve_prepared(PyObject *self, PyObject *args) {
    PyObject *l, *edges, *cap, *ls, *se, *consts, *hint;
    int n_lab, n_attr;
    if (!PyArg_ParseTuple(args, "OOOOiOiOO", &l, &edges, &cap, &ls, &n_lab, &se, &n_attr, &consts, &hint)) return NULL;
    Goal *G;
    Graph g;
    int r = goal_and_graph(cap, l, edges, &G, &g);
    if (r < 0) return NULL;
    if (r > 0) Py_RETURN_NONE;
    int hu[MAXN], hv[MAXN], nh = 0;
    if (hint != Py_None) {
        if (!PyList_Check(hint)) { PyErr_SetString(PyExc_TypeError, "hint: a flat list"); return NULL; }
        Py_ssize_t m = PyList_GET_SIZE(hint) / 2;
        if (m > MAXN) Py_RETURN_NONE;
        for (Py_ssize_t q = 0; q < m; q++) {
            if (as_int(PyList_GET_ITEM(hint, 2 * q), &hu[q]) || as_int(PyList_GET_ITEM(hint, 2 * q + 1), &hv[q])) return NULL;
            if (hu[q] < 0 || hu[q] >= g.n) { PyErr_SetString(PyExc_ValueError, "bad hint"); return NULL; }
        }
        nh = (int)m;
    }
    Tab t; Py_buffer b1, b2;
    if (parse_tab(ls, n_lab, se, n_attr, consts, &t, &b1, &b2) < 0) return NULL;
    Solver S;
    S.g1 = &g; S.G2 = G; S.t = &t;
    int ok = solve(&S, hu, hv, nh);
    PyBuffer_Release(&b1); PyBuffer_Release(&b2);
    if (!ok) Py_RETURN_NONE;
    PyObject *phi = phi_list(S.phi, g.n);
    if (!phi) return NULL;
    return Py_BuildValue("(dNl)", distance_of(&S), phi, S.expanded);
}

/* The plain enumeration alone, for graphs the Python solver has prepared and given an incumbent
 * (phi, its value): enumerate(l, edges, goal, lab_sav, n_lab, se, n_attr, consts, phi, val, limit)
 * -> None (more than ENUM_NODES connected nodes) | (finished, phi, val, visits). */
static PyObject *py_enumerate(PyObject *self, PyObject *args) {
    PyObject *l, *edges, *cap, *ls, *se, *consts, *phi0;
    int n_lab, n_attr;
    double val0;
    long limit;
    if (!PyArg_ParseTuple(args, "OOOOiOiOOdl", &l, &edges, &cap, &ls, &n_lab, &se, &n_attr, &consts, &phi0, &val0, &limit))
        return NULL;
    Goal *G;
    Graph g;
    int r = goal_and_graph(cap, l, edges, &G, &g);
    if (r < 0) return NULL;
    if (r > 0) Py_RETURN_NONE;
    if (!PyList_Check(phi0) || PyList_GET_SIZE(phi0) != g.n) { PyErr_SetString(PyExc_ValueError, "phi: one entry per node"); return NULL; }
    Tab t; Py_buffer b1, b2;
    if (parse_tab(ls, n_lab, se, n_attr, consts, &t, &b1, &b2) < 0) return NULL;
    Solver S;
    S.g1 = &g; S.G2 = G; S.t = &t;
    int ok = ids_in_tables(&S);
    if (ok) {
        structure(&S);
        if (S.ns > ENUM_NODES) ok = 0;
    }
    if (!ok) { PyBuffer_Release(&b1); PyBuffer_Release(&b2); Py_RETURN_NONE; }
    for (int u = 0; u < g.n; u++) {
        if (as_int(PyList_GET_ITEM(phi0, u), &S.phi[u])) { PyBuffer_Release(&b1); PyBuffer_Release(&b2); return NULL; }
    }
    S.val = val0;
    S.expanded = 0;
    int done = small_search(&S, limit);
    PyBuffer_Release(&b1); PyBuffer_Release(&b2);
    PyObject *phi = phi_list(S.phi, g.n);
    if (!phi) return NULL;
    return Py_BuildValue("(ONdl)", done ? Py_True : Py_False, phi, S.val, S.expanded);
}

/* ---- _max_matching: the pair bound's matching programme ------------------------------------ */

#define MM_HASH 16384 /* a step with more states than half of this raises OverflowError (Python runs it then) */

typedef struct {
    unsigned long long key[MM_HASH];
    double val[MM_HASH];
    unsigned char used[MM_HASH];
    int slots[MM_HASH];
    int n;
} mm_table;

static void mm_clear(mm_table *t) {
    for (int k = 0; k < t->n; k++) t->used[t->slots[k]] = 0;
    t->n = 0;
}

/* keep the larger value per key (Python: if nxt.get(s, -1.0) < v: nxt[s] = v) */
static int mm_put(mm_table *t, unsigned long long key, double v) {
    unsigned long long h = key * 0x9E3779B97F4A7C15ULL;
    int k = (int)(h >> 50) & (MM_HASH - 1);
    while (t->used[k]) {
        if (t->key[k] == key) {
            if (t->val[k] < v) t->val[k] = v;
            return 0;
        }
        k = (k + 1) & (MM_HASH - 1);
    }
    if (t->n >= MM_HASH / 2) return -1;
    t->used[k] = 1;
    t->key[k] = key;
    t->val[k] = -1.0 < v ? v : -1.0;
    t->slots[t->n++] = k;
    return 0;
}

static PyObject *py_max_matching(PyObject *self, PyObject *args) {
    PyObject *edges;
    Py_ssize_t max_states;
    if (!PyArg_ParseTuple(args, "O!n", &PyList_Type, &edges, &max_states)) return NULL;
    static double w[MAXN][MAXN];
    static int nb[MAXN][MAXN], deg[MAXN], has[MAXN];
    memset(deg, 0, sizeof deg);
    memset(has, 0, sizeof has);
    Py_ssize_t m = PyList_GET_SIZE(edges);
    for (Py_ssize_t k = 0; k < m; k++) {
        PyObject *e = PyList_GET_ITEM(edges, k);
        long u, v;
        double x;
        if (!PyArg_ParseTuple(e, "lld", &u, &v, &x)) return NULL;
        if (u < 0 || v < 0 || u >= MAXN || v >= MAXN || u == v) Py_RETURN_NONE;
        w[u][v] = w[v][u] = x;
        nb[u][deg[u]++] = (int)v;
        nb[v][deg[v]++] = (int)u;
        has[u] = has[v] = 1;
    }
    for (int u = 0; u < MAXN; u++) { /* neighbours in increasing order, as Python's sorted() */
        for (int a = 1; a < deg[u]; a++) {
            int x = nb[u][a], b = a - 1;
            while (b >= 0 && nb[u][b] > x) { nb[u][b + 1] = nb[u][b]; b--; }
            nb[u][b + 1] = x;
        }
    }
    static mm_table ta, tb;
    mm_table *cur = &ta, *nxt = &tb;
    int seen[MAXN] = {0};
    double total = 0.0;
    for (int start = 0; start < MAXN; start++) {
        if (!has[start] || seen[start]) continue;
        int order[MAXN], pos[MAXN], last[MAXN], len = 0;
        order[len++] = start;
        seen[start] = 1;
        for (int k = 0; k < len; k++)
            for (int a = 0; a < deg[order[k]]; a++) {
                int y = nb[order[k]][a];
                if (!seen[y]) { seen[y] = 1; order[len++] = y; }
            }
        for (int i = 0; i < len; i++) pos[order[i]] = i;
        for (int i = 0; i < len; i++) {
            int x = order[i], mx = -1;
            for (int a = 0; a < deg[x]; a++) if (pos[nb[x][a]] > mx) mx = pos[nb[x][a]];
            last[i] = mx;
        }
        mm_clear(cur);
        mm_put(cur, 0ULL, 0.0);
        for (int i = 0; i < len; i++) {
            int x = order[i];
            unsigned long long bit = 1ULL << i, done = 0ULL;
            mm_clear(nxt);
            for (int k = 0; k < cur->n; k++) {
                int sl = cur->slots[k];
                unsigned long long st = cur->key[sl];
                double val = cur->val[sl];
                if (mm_put(nxt, last[i] > i ? (st | bit) : st, val) < 0) goto overflow;
                for (int a = 0; a < deg[x]; a++) {
                    int y = nb[x][a], j = pos[y];
                    if (j >= i) continue;
                    unsigned long long b = 1ULL << j;
                    if (st & b)
                        if (mm_put(nxt, st & ~b, val + w[x][y]) < 0) goto overflow;
                }
            }
            for (int a = 0; a < deg[x]; a++) {
                int j = pos[nb[x][a]];
                if (j < i && last[j] == i) done |= 1ULL << j;
            }
            if (done) {
                mm_table *t = cur; /* merge nxt into cur with the closed nodes dropped */
                mm_clear(t);
                for (int k = 0; k < nxt->n; k++) {
                    int sl = nxt->slots[k];
                    mm_put(t, nxt->key[sl] & ~done, nxt->val[sl]);
                }
                cur = t; /* nxt is scratch again */
            } else {
                mm_table *t = cur;
                cur = nxt;
                nxt = t;
            }
            if (cur->n > max_states) Py_RETURN_NONE;
        }
        double best = -1.0;
        for (int k = 0; k < cur->n; k++) {
            double v = cur->val[cur->slots[k]];
            if (v > best) best = v;
        }
        total += best;
    }
    return PyFloat_FromDouble(total);
overflow: /* more states before merging than the table holds: the caller runs the Python programme */
    PyErr_SetString(PyExc_OverflowError, "max_matching: too many states");
    return NULL;
}

static PyMethodDef methods[] = {
    {"enumerate", py_enumerate, METH_VARARGS, "The plain enumeration from a given incumbent (larger graphs)."},
    {"max_matching", py_max_matching, METH_VARARGS, "The pair bound's matching programme; None past max_states."},
    {"goal", py_goal, METH_VARARGS, "A prepared goal's C form (l, edges) -> capsule, or None when too big."},
    {"solve_nx", py_solve_nx, METH_VARARGS, "Solve from a networkx graph's dicts; None when not for this path."},
    {"solve_prepared", py_solve_prepared, METH_VARARGS, "Solve from a PreparedGraph's lists; None when not for this path."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "_gedfast",
                                    "The GED kernel's small-graph path in C (see subta/scene/ged.py).", -1, methods};

PyMODINIT_FUNC PyInit__gedfast(void) {
    K_ORIENT = PyUnicode_InternFromString("orientation");
    K_SUPPORT = PyUnicode_InternFromString("support");
    K_ATTR = PyUnicode_InternFromString("attr");
    if (!K_ORIENT || !K_SUPPORT || !K_ATTR) return NULL;
    PyObject *m = PyModule_Create(&moddef);
    if (!m) return NULL;
    PyModule_AddIntConstant(m, "MAXN", MAXN);
    return m;
}
