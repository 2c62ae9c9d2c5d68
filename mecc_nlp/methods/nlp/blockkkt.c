/*
 * A symmetric indefinite solver for Ipopt's KKT systems of the full-space NLP, behind the calling
 * sequence of HSL's MA27 (ma27id, ma27ad, ma27bd, ma27cd), so that Ipopt loads it with the options
 * hsllib=<this library> and linear_solver=ma27.
 *
 * The NLP's KKT matrix is block bordered: each design point's variables (its S_i) and constraints
 * (its Lyapunov equation) meet only each other and a few shared variables (the free gains, an
 * epigraph variable). The analysis (ma27ad) finds that structure in the sparsity pattern alone:
 *   - the separator: among the variables of high degree, those whose removal makes the
 *     factorisation cheapest (choose_separator);
 *   - the blocks: the connected components of the rest (neighbouring small components merged).
 * The factorisation (ma27bd) factors every block densely, P K_b P^T = L_b D_b L_b^T (Bunch-Kaufman
 * pivoting, 1x1 and 2x2 pivots), and the Schur complement of the blocks on the separator,
 *   Z = K_ss - sum_b E_b^T K_b^-1 E_b,
 * the same way. The inertia is the sum of the blocks' and Z's (Haynsworth), which is what Ipopt's
 * inertia correction needs (INFO(15), the number of negative eigenvalues); a zero pivot is reported
 * as singularity (IFLAG = 3, INFO(2) the rank), as MA27 does. Any structure is solved correctly;
 * the structure only decides the speed. One difference from a general sparse solver: the blocks are
 * eliminated before the separator, so a block singular on its own (at the NLP's iterates: a point
 * whose loop has eigenvalues lambda_i + lambda_j = 0, where its Lyapunov operator is singular) is
 * reported singular even where pivoting into the separator would have got past it; Ipopt then
 * perturbs the system (its reaction to a singular factorisation) and goes on.
 *
 * Storage: Ipopt hands over the values in A(1:NZ); the factors go after them in A (ma27ad asks for
 * exactly that much, INFO(5)), the structure in IKEEP (ma27ad -> ma27bd) and IW (ma27bd -> ma27cd).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef int fint;

#define MAGIC 0x4d454343
#define HEAD 16
#define MIN_BLOCK 8       /* neighbouring components are merged up to at least this size */
#define MAX_BLOCK 6000    /* a dense block larger than this is refused (IFLAG = -5) */
/* A pivot is zero when it is exactly zero (up to underflow), as MA27 (CNTL(3) = 0) and MUMPS (no null
 * pivot detection) decide: a tiny pivot of an ill-conditioned KKT matrix is kept, and Ipopt's residual
 * test and iterative refinement judge the solve. Flagging pivots below 1e-16 of the block's largest
 * entry as zero made Ipopt regularise every iteration near COMPleib REA4's optimum (condition 1e16),
 * 53 iterations where MUMPS took 6. */
#define ZERO_PIVOT 1e-300

/* ------------------------------------------------------------------ dense Bunch-Kaufman LDL^T */

/* Factor the symmetric m x m matrix a (row major, its lower triangle read and written) in place: L
 * below the diagonal, D in d (diagonal) and e (e[k]: the 2x2 pivot's off-diagonal at k, k+1), piv:
 * LAPACK's convention (kp >= 0: 1x1 pivot, rows k and kp swapped; -1 - kp at k and k+1: 2x2 pivot,
 * rows k+1 and kp), L = P1 L1 P2 L2 ... as in LAPACK's dsytf2. Counts the negative and zero
 * eigenvalues of D. c is scratch of 2 m. */
static void bk_factor(double *a, int m, double *d, double *e, fint *piv, long *neg, long *zero, double *c) {
    const double alpha = (1.0 + sqrt(17.0)) / 8.0;
    const double tiny = ZERO_PIVOT;
#define A_(i, j) a[(long)(i) * m + (j)]
    int k = 0;
    while (k < m) {
        double absakk = fabs(A_(k, k));
        int imax = k;
        double colmax = 0.0;
        for (int i = k + 1; i < m; i++) {
            double v = fabs(A_(i, k));
            if (v > colmax) {
                colmax = v;
                imax = i;
            }
        }
        int kp, kstep = 1;
        if (fmax(absakk, colmax) <= tiny) { /* a zero column: a zero eigenvalue */
            piv[k] = k;
            d[k] = 0.0;
            e[k] = 0.0;
            for (int i = k + 1; i < m; i++) A_(i, k) = 0.0;
            (*zero)++;
            k++;
            continue;
        }
        if (absakk >= alpha * colmax) {
            kp = k;
        } else {
            double rowmax = 0.0; /* the largest off-diagonal of row/column imax in the trailing part */
            for (int j = k; j < imax; j++) rowmax = fmax(rowmax, fabs(A_(imax, j)));
            for (int i = imax + 1; i < m; i++) rowmax = fmax(rowmax, fabs(A_(i, imax)));
            if (absakk * rowmax >= alpha * colmax * colmax) {
                kp = k;
            } else if (fabs(A_(imax, imax)) >= alpha * rowmax) {
                kp = imax;
            } else {
                kp = imax;
                kstep = 2;
            }
        }
        int kk = k + kstep - 1;
        if (kp != kk) { /* swap rows and columns kk < kp of the trailing part, in the lower triangle */
            double t;
            for (int i = kp + 1; i < m; i++) {
                t = A_(i, kk), A_(i, kk) = A_(i, kp), A_(i, kp) = t;
            }
            for (int j = kk + 1; j < kp; j++) {
                t = A_(j, kk), A_(j, kk) = A_(kp, j), A_(kp, j) = t;
            }
            t = A_(kk, kk), A_(kk, kk) = A_(kp, kp), A_(kp, kp) = t;
            if (kstep == 2) {
                t = A_(k + 1, k), A_(k + 1, k) = A_(kp, k), A_(kp, k) = t;
            }
        }
        if (kstep == 1) {
            piv[k] = kp;
            double dk = A_(k, k);
            d[k] = dk;
            e[k] = 0.0;
            if (fabs(dk) <= tiny) {
                d[k] = 0.0;
                for (int i = k + 1; i < m; i++) A_(i, k) = 0.0;
                (*zero)++;
            } else {
                if (dk < 0) (*neg)++;
                for (int i = k + 1; i < m; i++) c[i] = A_(i, k);
                for (int i = k + 1; i < m; i++) {
                    double li = c[i] / dk;
                    double *row = a + (long)i * m;
                    for (int j = k + 1; j <= i; j++) row[j] -= li * c[j];
                    row[k] = li;
                }
            }
            k += 1;
        } else {
            piv[k] = -1 - kp;
            piv[k + 1] = -1 - kp;
            double d11 = A_(k, k), d21 = A_(k + 1, k), d22 = A_(k + 1, k + 1);
            double det = d11 * d22 - d21 * d21;
            d[k] = d11;
            e[k] = d21;
            d[k + 1] = d22;
            e[k + 1] = 0.0;
            if (det < 0) {
                (*neg)++;
            } else if (det > 0) {
                if (d11 + d22 < 0) *neg += 2;
            } else {
                *zero += 2;
            }
            double *c1 = c, *c2 = c + m;
            for (int i = k + 2; i < m; i++) {
                c1[i] = A_(i, k);
                c2[i] = A_(i, k + 1);
            }
            for (int i = k + 2; i < m; i++) {
                double l1 = det != 0 ? (c1[i] * d22 - c2[i] * d21) / det : 0.0;
                double l2 = det != 0 ? (c2[i] * d11 - c1[i] * d21) / det : 0.0;
                double *row = a + (long)i * m;
                for (int j = k + 2; j <= i; j++) row[j] -= l1 * c1[j] + l2 * c2[j];
                row[k] = l1;
                row[k + 1] = l2;
            }
            k += 2;
        }
    }
#undef A_
}

/* X <- L^-1 P X for the m x s matrix X (row major: a row per unknown, s right-hand sides; s = 1: a vector) */
static void bk_forward(const double *a, int m, const fint *piv, double *X, long s) {
    int k = 0;
    while (k < m) {
        if (piv[k] >= 0) {
            int kp = piv[k];
            if (kp != k)
                for (long r = 0; r < s; r++) {
                    double t = X[(long)k * s + r];
                    X[(long)k * s + r] = X[(long)kp * s + r];
                    X[(long)kp * s + r] = t;
                }
            const double *xk = X + (long)k * s;
            for (int i = k + 1; i < m; i++) {
                double l = a[(long)i * m + k];
                if (l == 0.0) continue;
                double *xi = X + (long)i * s;
                for (long r = 0; r < s; r++) xi[r] -= l * xk[r];
            }
            k += 1;
        } else {
            int kp = -1 - piv[k];
            if (kp != k + 1)
                for (long r = 0; r < s; r++) {
                    double t = X[(long)(k + 1) * s + r];
                    X[(long)(k + 1) * s + r] = X[(long)kp * s + r];
                    X[(long)kp * s + r] = t;
                }
            const double *x1 = X + (long)k * s, *x2 = X + (long)(k + 1) * s;
            for (int i = k + 2; i < m; i++) {
                double l1 = a[(long)i * m + k], l2 = a[(long)i * m + k + 1];
                double *xi = X + (long)i * s;
                for (long r = 0; r < s; r++) xi[r] -= l1 * x1[r] + l2 * x2[r];
            }
            k += 2;
        }
    }
}

/* X <- D^-1 X for the m x s matrix X (a zero pivot's part is set to zero) */
static void bk_diag(const double *d, const double *e, int m, const fint *piv, double *X, long s) {
    int k = 0;
    while (k < m) {
        double *x1 = X + (long)k * s;
        if (piv[k] >= 0) {
            double inv = d[k] != 0.0 ? 1.0 / d[k] : 0.0;
            for (long r = 0; r < s; r++) x1[r] *= inv;
            k += 1;
        } else {
            double d11 = d[k], d21 = e[k], d22 = d[k + 1];
            double det = d11 * d22 - d21 * d21;
            double *x2 = x1 + s;
            double i11 = det != 0 ? d22 / det : 0.0, i12 = det != 0 ? -d21 / det : 0.0, i22 = det != 0 ? d11 / det : 0.0;
            for (long r = 0; r < s; r++) {
                double u = x1[r], v = x2[r];
                x1[r] = i11 * u + i12 * v;
                x2[r] = i12 * u + i22 * v;
            }
            k += 2;
        }
    }
}

/* x <- P^T L^-T x */
static void bk_backward(const double *a, int m, const fint *piv, double *x) {
    int k = m - 1;
    while (k >= 0) {
        if (piv[k] >= 0) {
            double s = 0.0;
            for (int i = k + 1; i < m; i++) s += a[(long)i * m + k] * x[i];
            x[k] -= s;
            int kp = piv[k];
            double t = x[k];
            x[k] = x[kp];
            x[kp] = t;
            k -= 1;
        } else { /* the 2x2 pivot at k - 1, k */
            int k0 = k - 1;
            double s1 = 0.0, s2 = 0.0;
            for (int i = k + 1; i < m; i++) {
                s1 += a[(long)i * m + k0] * x[i];
                s2 += a[(long)i * m + k] * x[i];
            }
            x[k0] -= s1;
            x[k] -= s2;
            int kp = -1 - piv[k];
            double t = x[k];
            x[k] = x[kp];
            x[kp] = t;
            k -= 2;
        }
    }
}

/* ------------------------------------------------------------------ the structure */

/* IKEEP (3N): [0, N) the permutation (the original index at each position: the blocks in turn, then
 * the separator), [N, 2N) its inverse, [2N] the separator's size s, [2N + 1, 2N + nb) the blocks'
 * starts after the first. NSTEPS: the number of blocks nb. */

typedef struct {
    long n, nz, nb, s, maxm;
    const fint *perm, *pos;
    long *start;  /* nb + 1 */
    long *aoff;   /* nb + 1: each block's offset in A (from A's base), then Z's */
    long need_a;  /* doubles after NZ */
    long need_iw; /* ints */
} Layout;

static long block_doubles(long m, long s) { return m * m + s * m + 2 * m; }

static int layout_from(Layout *L, long n, long nz, const fint *ikeep, long nb) {
    L->n = n;
    L->nz = nz;
    L->nb = nb;
    L->perm = ikeep;
    L->pos = ikeep + n;
    L->s = ikeep[2 * n];
    L->start = (long *)malloc(sizeof(long) * (nb + 1));
    L->aoff = (long *)malloc(sizeof(long) * (nb + 1));
    if (!L->start || !L->aoff) return -1;
    L->start[0] = 0;
    for (long b = 1; b < nb; b++) L->start[b] = ikeep[2 * n + b];
    L->start[nb] = n - L->s;
    long off = 0;
    L->maxm = 0;
    for (long b = 0; b < nb; b++) {
        long m = L->start[b + 1] - L->start[b];
        if (m > L->maxm) L->maxm = m;
        L->aoff[b] = off;
        off += block_doubles(m, L->s);
    }
    L->aoff[nb] = off;
    off += L->s * L->s + 2 * L->s;
    L->need_a = off;
    L->need_iw = HEAD + 2 * n + nb + 1;
    return 0;
}

static void layout_free(Layout *L) {
    free(L->start);
    free(L->aoff);
}

static int find(fint *parent, int v) {
    while (parent[v] != v) {
        parent[v] = parent[parent[v]];
        v = parent[v];
    }
    return v;
}

/* The separator: among the nodes of high degree (above twice the median; at most MAX_CANDIDATES, the
 * highest), the set that minimises the factorisation's flops, sum_b (m_b^3 / 3 + s m_b^2 + s^2 m_b)
 * + s^3 / 3. With every candidate out, the components of the rest are found (union-find); then the
 * candidates are put back one by one, lowest degree first, each merging the components it touches,
 * and the cheapest point is kept: a node that only joins its own block's nodes goes back in (it made
 * the separator larger for nothing); one that joins all the blocks (a gain) stays out. */
#define MAX_CANDIDATES 2048

typedef struct {
    fint *parent, *size;
    double s1, s2, s3; /* sums over the components of m, m^2, m^3 */
} Forest;

static int forest_find(Forest *F, int v) { return find(F->parent, v); }

static void forest_union(Forest *F, int a, int b) {
    a = forest_find(F, a);
    b = forest_find(F, b);
    if (a == b) return;
    double x = F->size[a], y = F->size[b], z = x + y;
    F->s2 += z * z - x * x - y * y;
    F->s3 += z * z * z - x * x * x - y * y * y;
    if (F->size[a] < F->size[b]) {
        int t = a;
        a = b;
        b = t;
    }
    F->parent[b] = a;
    F->size[a] += F->size[b];
}

static double flops(const Forest *F, double s) { return F->s3 / 3.0 + s * F->s2 + s * s * F->s1 + s * s * s / 3.0; }

static int by_degree_desc(const void *x, const void *y) {
    const fint *a = (const fint *)x, *b = (const fint *)y; /* pairs (degree, node) */
    if (a[0] != b[0]) return a[0] < b[0] ? 1 : -1;
    return a[1] < b[1] ? -1 : (a[1] > b[1]);
}

static int choose_separator(long n, long nz, const fint *IRN, const fint *ICN, const fint *deg, char *sep) {
    memset(sep, 0, n);
    if (n < 2 * MIN_BLOCK) return 0;
    /* the median degree */
    long median = 0, acc = 0;
    fint *hist = (fint *)calloc(n + 1, sizeof(fint));
    if (!hist) return -1;
    for (long v = 0; v < n; v++) hist[deg[v] < n ? deg[v] : n]++;
    for (long t = 0; t <= n; t++) {
        acc += hist[t];
        if (2 * acc >= n) {
            median = t;
            break;
        }
    }
    free(hist);
    long nc = 0;
    for (long v = 0; v < n; v++) nc += deg[v] > 2 * median + 1;
    if (nc == 0) return 0;
    fint *pairs = (fint *)malloc(sizeof(fint) * 2 * nc);
    if (!pairs) return -1;
    nc = 0;
    for (long v = 0; v < n; v++)
        if (deg[v] > 2 * median + 1) {
            pairs[2 * nc] = deg[v];
            pairs[2 * nc + 1] = (fint)v;
            nc++;
        }
    qsort(pairs, nc, 2 * sizeof(fint), by_degree_desc);
    if (nc > MAX_CANDIDATES) nc = MAX_CANDIDATES;
    /* the candidates' edges (CSR), and the forest of the rest */
    char *out = (char *)calloc(n, 1);
    long *ptr = (long *)calloc(n + 1, sizeof(long));
    Forest F;
    F.parent = (fint *)malloc(sizeof(fint) * n);
    F.size = (fint *)malloc(sizeof(fint) * n);
    if (!out || !ptr || !F.parent || !F.size) {
        free(pairs), free(out), free(ptr), free(F.parent), free(F.size);
        return -1;
    }
    for (long c = 0; c < nc; c++) out[pairs[2 * c + 1]] = 1;
    for (long q = 0; q < nz; q++) {
        long i = IRN[q] - 1, j = ICN[q] - 1;
        if (i == j) continue;
        if (out[i]) ptr[i + 1]++;
        if (out[j]) ptr[j + 1]++;
    }
    for (long v = 0; v < n; v++) ptr[v + 1] += ptr[v];
    fint *adj = (fint *)malloc(sizeof(fint) * (ptr[n] + 1));
    long *fill = (long *)malloc(sizeof(long) * (n + 1));
    if (!adj || !fill) {
        free(pairs), free(out), free(ptr), free(F.parent), free(F.size), free(adj), free(fill);
        return -1;
    }
    memcpy(fill, ptr, sizeof(long) * (n + 1));
    for (long v = 0; v < n; v++) {
        F.parent[v] = (fint)v;
        F.size[v] = 1;
    }
    F.s1 = F.s2 = F.s3 = (double)(n - nc);
    for (long q = 0; q < nz; q++) {
        long i = IRN[q] - 1, j = ICN[q] - 1;
        if (i == j) continue;
        if (out[i]) adj[fill[i]++] = (fint)j;
        if (out[j]) adj[fill[j]++] = (fint)i;
        if (!out[i] && !out[j]) forest_union(&F, (int)i, (int)j);
    }
    long best_k = nc;
    double best = flops(&F, (double)nc);
    for (long c = nc - 1; c >= 0; c--) { /* put candidate c back: candidates [0, c) stay out */
        int v = pairs[2 * c + 1];
        out[v] = 0;
        F.s1 += 1.0, F.s2 += 1.0, F.s3 += 1.0;
        for (long q = ptr[v]; q < ptr[v + 1]; q++)
            if (!out[adj[q]]) forest_union(&F, v, adj[q]);
        double cost = flops(&F, (double)c);
        if (cost < best) {
            best = cost;
            best_k = c;
        }
    }
    for (long c = 0; c < best_k; c++) sep[pairs[2 * c + 1]] = 1;
    free(pairs), free(out), free(ptr), free(F.parent), free(F.size), free(adj), free(fill);
    return 0;
}

void ma27id(fint *ICNTL, double *CNTL) {
    memset(ICNTL, 0, 30 * sizeof(fint));
    memset(CNTL, 0, 5 * sizeof(double));
    CNTL[0] = 0.1;
}

void ma27ad(const fint *N, const fint *NZ, const fint *IRN, const fint *ICN, fint *IW, const fint *LIW, fint *IKEEP,
            fint *IW1, fint *NSTEPS, fint *IFLAG, const fint *ICNTL, const double *CNTL, fint *INFO, double *OPS) {
    (void)IW, (void)LIW, (void)IW1, (void)IFLAG, (void)ICNTL, (void)CNTL;
    long n = *N, nz = *NZ;
    memset(INFO, 0, 20 * sizeof(fint));
    *OPS = 0.0;
    if (n <= 0 || nz < 0) { /* nothing to factor (MA27: IFLAG = -1 for N < 1, -2 for NZ < 0) */
        INFO[0] = n <= 0 ? -1 : -2;
        INFO[1] = (fint)(n <= 0 ? n : nz);
        return;
    }
    fint *deg = (fint *)calloc(n + 1, sizeof(fint));
    fint *parent = (fint *)malloc(sizeof(fint) * (n + 1));
    fint *comp = (fint *)malloc(sizeof(fint) * (n + 1));
    fint *size = (fint *)calloc(n + 1, sizeof(fint));
    char *sep = (char *)calloc(n + 1, 1);
    if (!deg || !parent || !comp || !size || !sep) {
        INFO[0] = -1;
        goto done;
    }
    for (long q = 0; q < nz; q++) {
        long i = IRN[q] - 1, j = ICN[q] - 1;
        if (i < 0 || i >= n || j < 0 || j >= n) {
            INFO[0] = 1; /* an index out of range: Ipopt reports it */
            goto done;
        }
        if (i != j) {
            deg[i]++;
            deg[j]++;
        }
    }
    /* the separator (choose_separator) */
    if (choose_separator(n, nz, IRN, ICN, deg, sep)) {
        INFO[0] = -1;
        goto done;
    }
    for (long v = 0; v < n; v++) parent[v] = (fint)v;
    for (long q = 0; q < nz; q++) {
        long i = IRN[q] - 1, j = ICN[q] - 1;
        if (i == j || sep[i] || sep[j]) continue;
        int a = find(parent, (int)i), b = find(parent, (int)j);
        if (a != b) parent[a < b ? b : a] = a < b ? a : b;
    }
    /* blocks: components in the order of their lowest index, neighbours merged up to MIN_BLOCK */
    {
        long nb = 0, s = 0, cur = -1, cursize = 0;
        for (long v = 0; v < n; v++) comp[v] = -1;
        fint *blockof = (fint *)malloc(sizeof(fint) * (n + 1)); /* the block of each component root */
        if (!blockof) {
            INFO[0] = -1;
            goto done;
        }
        for (long v = 0; v < n; v++) blockof[v] = -1;
        for (long v = 0; v < n; v++) /* the components' sizes, at their roots */
            if (!sep[v]) size[find(parent, (int)v)]++;
        for (long v = 0; v < n; v++) {
            if (sep[v]) {
                s++;
                continue;
            }
            int r = find(parent, (int)v);
            if (blockof[r] < 0) { /* a new component: a block of its own unless the current one is small */
                if (cur < 0 || cursize >= MIN_BLOCK) {
                    cur = nb++;
                    cursize = 0;
                }
                blockof[r] = (fint)cur;
                cursize += size[r];
            }
            comp[v] = blockof[r];
        }
        /* the blocks' sizes, in place of the components' */
        for (long v = 0; v < n; v++) size[v] = 0;
        for (long v = 0; v < n; v++)
            if (!sep[v]) size[comp[v]]++;
        free(blockof);
        if (nb == 0) nb = 1; /* the separator alone (no blocks): one empty block */
        /* the permutation: blocks in turn, then the separator */
        long *fill = (long *)calloc(nb + 1, sizeof(long));
        if (!fill) {
            INFO[0] = -1;
            goto done;
        }
        long off = 0, maxm = 0;
        for (long b = 0; b < nb; b++) {
            fill[b] = off;
            off += size[b];
            if (size[b] > maxm) maxm = size[b];
        }
        long sepat = off;
        for (long v = 0; v < n; v++) {
            long p = sep[v] ? sepat++ : fill[comp[v]]++;
            IKEEP[p] = (fint)v;
            IKEEP[n + v] = (fint)p;
        }
        IKEEP[2 * n] = (fint)s;
        off = 0;
        for (long b = 0; b < nb; b++) {
            if (b > 0) IKEEP[2 * n + b] = (fint)off;
            off += size[b];
        }
        free(fill);
        if (maxm > MAX_BLOCK || s > MAX_BLOCK) {
            INFO[0] = -5;
            INFO[1] = (fint)(maxm > s ? maxm : s);
            goto done;
        }
        *NSTEPS = (fint)nb;
        Layout L;
        if (layout_from(&L, n, nz, IKEEP, nb)) {
            INFO[0] = -1;
            goto done;
        }
        long need = nz + L.need_a;
        double ops = 0.0;
        for (long b = 0; b < nb; b++) {
            double m = (double)(L.start[b + 1] - L.start[b]);
            ops += m * m * m / 3.0 + s * m * m + (double)s * s * m;
        }
        ops += (double)s * s * s / 3.0;
        *OPS = ops;
        if (need > 2147483647L) {
            INFO[0] = -4;
            INFO[1] = 2147483647;
        } else {
            INFO[4] = (fint)need;
            INFO[5] = (fint)L.need_iw;
        }
        layout_free(&L);
    }
done:
    free(deg);
    free(parent);
    free(comp);
    free(size);
    free(sep);
}

void ma27bd(const fint *N, const fint *NZ, const fint *IRN, const fint *ICN, double *A, const fint *LA, fint *IW,
            const fint *LIW, const fint *IKEEP, const fint *NSTEPS, fint *MAXFRT, fint *IW1, const fint *ICNTL,
            const double *CNTL, fint *INFO) {
    (void)IW1, (void)ICNTL, (void)CNTL;
    long n = *N, nz = *NZ, nb = *NSTEPS;
    memset(INFO, 0, 20 * sizeof(fint));
    if (n <= 0 || nz < 0 || nb < 1 || nb > n) { /* not a structure of ma27ad's */
        INFO[0] = -1;
        return;
    }
    Layout L;
    if (layout_from(&L, n, nz, IKEEP, nb)) {
        INFO[0] = -1;
        return;
    }
    long s = L.s;
    if (*LIW < L.need_iw) {
        INFO[0] = -3;
        INFO[1] = (fint)L.need_iw;
        layout_free(&L);
        return;
    }
    if (*LA < nz + L.need_a) {
        INFO[0] = -4;
        INFO[1] = (fint)(nz + L.need_a);
        layout_free(&L);
        return;
    }
    double *F = A + nz;                  /* the factors */
    fint *piv = IW + HEAD + n;           /* pivots, by position */
    fint *blk = (fint *)malloc(sizeof(fint) * (n + 1)); /* the block of each position */
    double *scratch = (double *)malloc(sizeof(double) * (2 * L.maxm + 2 * s + 2 + s * L.maxm));
    if (!blk || !scratch) {
        INFO[0] = -1;
        free(blk);
        free(scratch);
        layout_free(&L);
        return;
    }
    for (long b = 0; b < nb; b++)
        for (long p = L.start[b]; p < L.start[b + 1]; p++) blk[p] = (fint)b;
    memset(F, 0, sizeof(double) * L.need_a);
    double *Z = F + L.aoff[nb];
    /* assembly: (i, j) and (j, i) are the same entry; duplicates are summed */
    for (long q = 0; q < nz; q++) {
        long i = IRN[q] - 1, j = ICN[q] - 1;
        double v = A[q];
        long pi = L.pos[i], pj = L.pos[j];
        int si = pi >= n - s, sj = pj >= n - s;
        if (si && sj) {
            long a = pi - (n - s), c = pj - (n - s);
            Z[a * s + c] += v;
            if (a != c) Z[c * s + a] += v;
        } else if (si || sj) { /* a block's coupling to the separator: E_b (m x s) */
            long pb = si ? pj : pi, ps = si ? pi : pj;
            long b = blk[pb], m = L.start[b + 1] - L.start[b];
            F[L.aoff[b] + m * m + (pb - L.start[b]) * s + (ps - (n - s))] += v;
        } else {
            long b = blk[pi], m = L.start[b + 1] - L.start[b];
            if (blk[pj] != b) { /* cannot happen: the blocks are connected components */
                INFO[0] = -1;
                break;
            }
            long li = pi - L.start[b], lj = pj - L.start[b];
            double *K = F + L.aoff[b];
            K[li * m + lj] += v;
            if (li != lj) K[lj * m + li] += v;
        }
    }
    long neg = 0, zero = 0;
    if (INFO[0] == 0) {
        double *c = scratch, *t = scratch + 2 * L.maxm + 2 * s + 2;
        for (long b = 0; b < nb; b++) {
            long m = L.start[b + 1] - L.start[b];
            if (m == 0) continue;
            double *K = F + L.aoff[b], *V = K + m * m, *d = V + s * m, *e = d + m;
            fint *pv = piv + L.start[b];
            bk_factor(K, (int)m, d, e, pv, &neg, &zero, c);
            /* V = L^-1 P E (m x s); Z -= V^T D^-1 V */
            if (s == 0) continue;
            bk_forward(K, (int)m, pv, V, s);
            memcpy(t, V, sizeof(double) * m * s);
            bk_diag(d, e, (int)m, pv, t, s);
            for (long l = 0; l < m; l++) {
                const double *tl = t + l * s, *vl = V + l * s;
                for (long r = 0; r < s; r++) {
                    double x = tl[r];
                    double *zr = Z + r * s;
                    for (long q = 0; q < s; q++) zr[q] -= x * vl[q];
                }
            }
        }
        if (s > 0) {
            double *dz = Z + s * s, *ez = dz + s;
            bk_factor(Z, (int)s, dz, ez, piv + (n - s), &neg, &zero, c);
        }
    }
    if (INFO[0] == 0) {
        IW[0] = MAGIC;
        IW[1] = (fint)n;
        IW[2] = (fint)nb;
        IW[3] = (fint)s;
        IW[4] = (fint)nz;
        IW[5] = (fint)L.maxm;
        for (long p = 0; p < n; p++) IW[HEAD + p] = L.perm[p];
        for (long b = 0; b <= nb; b++) IW[HEAD + 2 * n + b] = (fint)L.start[b];
        INFO[14] = (fint)neg;
        INFO[8] = (fint)L.need_a;
        INFO[9] = (fint)L.need_iw;
        if (zero > 0) {
            INFO[0] = 3;
            INFO[1] = (fint)(n - zero);
        }
        *MAXFRT = (fint)(L.maxm + s + 1);
    }
    free(blk);
    free(scratch);
    layout_free(&L);
}

/* One block's factors in A (from its offset, advanced past them): the dense factor K (m x m), the border
 * V = L^-1 P E (m x s), D's diagonal d and off-diagonal e, and its pivots. */
typedef struct {
    long m;
    const double *K, *V, *d, *e;
    const fint *piv;
} View;

static View view(const double *F, long *off, const fint *start, const fint *piv, long b, long s) {
    View v;
    v.m = start[b + 1] - start[b];
    v.K = F + *off;
    v.V = v.K + v.m * v.m;
    v.d = v.V + s * v.m;
    v.e = v.d + v.m;
    v.piv = piv + start[b];
    *off += block_doubles(v.m, s);
    return v;
}

void ma27cd(const fint *N, const double *A, const fint *LA, const fint *IW, const fint *LIW, double *W,
            const fint *MAXFRT, double *RHS, fint *IW1, const fint *NSTEPS, const fint *ICNTL, const double *CNTL) {
    (void)LA, (void)LIW, (void)MAXFRT, (void)IW1, (void)NSTEPS, (void)ICNTL, (void)CNTL;
    long n = *N;
    if (IW[0] != MAGIC || IW[1] != n) return;
    long nb = IW[2], s = IW[3], nz = IW[4];
    const fint *perm = IW + HEAD, *piv = IW + HEAD + n, *start = IW + HEAD + 2 * n;
    const double *F = A + nz;
    long zoff = 0;
    for (long b = 0; b < nb; b++) zoff += block_doubles(start[b + 1] - start[b], s);
    const double *Z = F + zoff;
    double *y = W, *xs = W + IW[5]; /* a block's part (maxm), the separator's (s) */
    for (long r = 0; r < s; r++) xs[r] = RHS[perm[n - s + r]];
    /* forward: y_b = L_b^-1 P_b r_b, kept in RHS; xs -= V_b^T D_b^-1 y_b (V_b = L_b^-1 P_b E_b, m x s) */
    long off = 0;
    for (long b = 0; b < nb; b++) {
        View v = view(F, &off, start, piv, b, s);
        if (v.m == 0) continue;
        for (long l = 0; l < v.m; l++) y[l] = RHS[perm[start[b] + l]];
        bk_forward(v.K, (int)v.m, v.piv, y, 1);
        for (long l = 0; l < v.m; l++) RHS[perm[start[b] + l]] = y[l];
        if (s == 0) continue;
        bk_diag(v.d, v.e, (int)v.m, v.piv, y, 1);
        for (long l = 0; l < v.m; l++)
            for (long r = 0; r < s; r++) xs[r] -= v.V[l * s + r] * y[l];
    }
    if (s > 0) { /* the separator: Z x_s = r_s - sum_b E_b^T K_b^-1 r_b */
        const double *dz = Z + s * s, *ez = dz + s;
        const fint *pz = piv + (n - s);
        bk_forward(Z, (int)s, pz, xs, 1);
        bk_diag(dz, ez, (int)s, pz, xs, 1);
        bk_backward(Z, (int)s, pz, xs);
    }
    /* back: x_b = P_b^T L_b^-T D_b^-1 (y_b - V_b x_s) */
    off = 0;
    for (long b = 0; b < nb; b++) {
        View v = view(F, &off, start, piv, b, s);
        for (long l = 0; l < v.m; l++) {
            double acc = RHS[perm[start[b] + l]];
            for (long r = 0; r < s; r++) acc -= v.V[l * s + r] * xs[r];
            y[l] = acc;
        }
        if (v.m == 0) continue;
        bk_diag(v.d, v.e, (int)v.m, v.piv, y, 1);
        bk_backward(v.K, (int)v.m, v.piv, y);
        for (long l = 0; l < v.m; l++) RHS[perm[start[b] + l]] = y[l];
    }
    for (long r = 0; r < s; r++) RHS[perm[n - s + r]] = xs[r];
}
