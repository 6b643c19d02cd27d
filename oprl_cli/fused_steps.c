/* oprl's compiled step loop: many SGD steps of K stacked ReLU MLPs in one call.
 *
 * The AWR engine (oprl_cli/rl/awr_batched.py) trains K small MLPs (128-64 units, batch 256)
 * whose gradient step is some twenty short operations; in Python each costs dispatch and
 * allocation on top of its arithmetic. This file runs a whole block of steps per call: the
 * forward pass with the bias and the ReLU fused into one pass over each layer's output, the
 * loss's gradient, the backward pass with the ReLU mask applied in place, and SGD with
 * momentum folded into the weight-gradient products (buf = momentum * buf + h^T g is one GEMM
 * with beta = momentum), all in buffers allocated once. The matrix products are those of the
 * BLAS inside torch (libtorch_cpu's sgemm_, the MKL torch itself calls), so the arithmetic is
 * torch's up to the order of rounding.
 *
 * No torch header is needed: the library is plain C over float pointers, loaded with ctypes
 * by oprl_cli/fused.py, which builds it with the system's C compiler on first use (or at
 * `make` time) and falls back to the pure-torch loop when it cannot.
 *
 * Layout (all row-major, float32, contiguous):
 *   W[i]   (K, d[i], d[i+1])   layer i's weights of the K runs (x @ W + b)
 *   b[i]   (K, 1, d[i+1])
 *   mW[i], mb[i]               their momentum buffers (same shapes)
 *   X      (n, K, B, d[0])     the block's inputs
 *   Y      critic: (n, K, B, 1) targets; gaussian actor: (n, K, B, A) actions;
 *          discrete actor: (n, K, B) action indices (int64, passed as Yi)
 *   Wt     actor: (n, K, B) the samples' weights (AWR's advantage weights); unused by critic
 *   R      (n, K, B, out) residuals kept for the block's loss: critic v - y; gaussian a - mu
 *   V      gaussian actor with a bound penalty: (n, K, B, A) mu - clamp(mu, -1, 1), else NULL
 *   acc    discrete actor: (K,) accumulates -sum w log pi(a|s) / B over the steps
 *   work   at least oprl_workspace_floats(L, d, B) floats
 */
#include <math.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include <stdint.h>
#include <string.h>

/* BLAS (column-major, Fortran interface) as exported by libtorch_cpu. */
extern void sgemm_(const char *transa, const char *transb, const int *m, const int *n,
                   const int *k, const float *alpha, const float *a, const int *lda,
                   const float *b, const int *ldb, const float *beta, float *c,
                   const int *ldc);

#define MAX_LAYERS 16

/* Row-major C (M x N) = alpha op(A) op(B) + beta C with op(A) M x Kd, op(B) Kd x N. */
static void gemm_rm(int ta, int tb, int M, int N, int Kd, float alpha, const float *A, int lda,
                    const float *B, int ldb, float beta, float *C, int ldc) {
    /* row-major C = op(A) op(B)  <=>  column-major C^T = op(B)^T op(A)^T */
    const char cb = tb ? 'T' : 'N', ca = ta ? 'T' : 'N';
    sgemm_(&cb, &ca, &N, &M, &Kd, &alpha, B, &ldb, A, &lda, &beta, C, &ldc);
}


/* Layers with at most NARROW outputs (the value head, a 2-D action's mean) are matrix-vector
 * products that the BLAS runs far below its rate (a 256 x 64 x 1 product: 4 GFLOP/s against
 * 80 for 256 x 128 x 64 on the development machine); they get plain loops instead. */
#define NARROW 8

/* o (rows x dout) = h (rows x din) @ W (din x dout), dout <= NARROW */
static void narrow_forward(int rows, int din, int dout, const float *h, const float *W,
                           float *o) {
    float Wt[NARROW * 1024];
    const float *wt = Wt;
    if (din <= 1024) {
        for (int c = 0; c < dout; c++)
            for (int i = 0; i < din; i++) Wt[c * din + i] = W[(int64_t)i * dout + c];
    } else {
        wt = 0;
    }
    for (int r = 0; r < rows; r++) {
        const float *hr = h + (int64_t)r * din;
        for (int c = 0; c < dout; c++) {
            float s = 0.0f;
            if (wt) {
                const float *w = wt + c * din;
#pragma omp simd reduction(+ : s)
                for (int i = 0; i < din; i++) s += hr[i] * w[i];
            } else {
                for (int i = 0; i < din; i++) s += hr[i] * W[(int64_t)i * dout + c];
            }
            o[(int64_t)r * dout + c] = s;
        }
    }
}

/* m (din x dout) = beta * m + h^T g with h (B x din), g (B x dout), dout <= NARROW */
static void narrow_weight_grad(int B, int din, int dout, const float *h, const float *g,
                               float beta, float *m) {
    const int64_t n = (int64_t)din * dout;
    if (beta == 0.0f) {
        for (int64_t j = 0; j < n; j++) m[j] = 0.0f;
    } else {
        for (int64_t j = 0; j < n; j++) m[j] *= beta;
    }
    if (dout == 1) {
        for (int r = 0; r < B; r++) {
            const float gr = g[r];
            const float *hr = h + (int64_t)r * din;
#pragma omp simd
            for (int i = 0; i < din; i++) m[i] += hr[i] * gr;
        }
        return;
    }
    for (int r = 0; r < B; r++) {
        const float *hr = h + (int64_t)r * din, *gr = g + (int64_t)r * dout;
        for (int i = 0; i < din; i++) {
            const float hv = hr[i];
            float *mi = m + (int64_t)i * dout;
            for (int c = 0; c < dout; c++) mi[c] += hv * gr[c];
        }
    }
}

/* gi (B x din) = g (B x dout) @ W^T, W (din x dout), dout <= NARROW */
static void narrow_input_grad(int B, int din, int dout, const float *g, const float *W,
                              float *gi) {
    for (int r = 0; r < B; r++) {
        const float *gr = g + (int64_t)r * dout;
        float *o = gi + (int64_t)r * din;
        if (dout == 1) {
            const float gv = gr[0];
#pragma omp simd
            for (int i = 0; i < din; i++) o[i] = gv * W[i];
            continue;
        }
        for (int i = 0; i < din; i++) {
            const float *wi = W + (int64_t)i * dout;
            float s = 0.0f;
            for (int c = 0; c < dout; c++) s += gr[c] * wi[c];
            o[i] = s;
        }
    }
}

int oprl_abi_version(void) { return 4; }

int64_t oprl_workspace_floats(int L, const int *d, int B) {
    int64_t n = 0;
    for (int i = 1; i < L; i++) n += 2 * (int64_t)B * d[i];  /* activations + their grads */
    n += 2 * (int64_t)B * d[L];                                /* output + its gradient */
    return n;
}

/* Forward pass of run k: hs[i] (B x d[i]) are the inputs of layer i, out (B x d[L]). */
static void forward(int L, const int *d, int B, int k, float *const *W, float *const *b,
                    const float *x, float **hs, float *out) {
    hs[0] = (float *)x;
    for (int i = 0; i < L; i++) {
        const int din = d[i], dout = d[i + 1];
        const float *Wk = W[i] + (int64_t)k * din * dout;
        const float *bk = b[i] + (int64_t)k * dout;
        float *o = (i == L - 1) ? out : hs[i + 1];
        if (dout <= NARROW)
            narrow_forward(B, din, dout, hs[i], Wk, o);
        else
            gemm_rm(0, 0, B, dout, din, 1.0f, hs[i], din, Wk, dout, 0.0f, o, dout);
        if (i < L - 1) {
            for (int r = 0; r < B; r++) {
                float *row = o + (int64_t)r * dout;
                for (int c = 0; c < dout; c++) {
                    const float v = row[c] + bk[c];
                    row[c] = v > 0.0f ? v : 0.0f;
                }
            }
        } else {
            for (int r = 0; r < B; r++) {
                float *row = o + (int64_t)r * dout;
                for (int c = 0; c < dout; c++) row[c] += bk[c];
            }
        }
    }
}

/* Gradients of stacked run k from gs[L] = d loss / d out (B x d[L]), hs[i] the inputs of layer
 * i, accumulated as GW = beta * GW + grad (and Gb): beta = 0 gives the gradients, beta =
 * momentum updates SGD's momentum buffers in the same pass (gs[1..L-1]: scratch). */
static void stacked_grads(int L, const int *d, int B, int k, float *const *W, float *const *GW,
                          float *const *Gb, float **hs, float **gs, float beta) {
    for (int i = L - 1; i >= 0; i--) {
        const int din = d[i], dout = d[i + 1];
        const int64_t wo = (int64_t)k * din * dout, bo = (int64_t)k * dout;
        const float *g = gs[i + 1];
        if (dout <= NARROW)
            narrow_weight_grad(B, din, dout, hs[i], g, beta, GW[i] + wo);
        else
            gemm_rm(1, 0, din, dout, B, 1.0f, hs[i], din, g, dout, beta, GW[i] + wo, dout);
        float *gb = Gb[i] + bo;
        for (int c = 0; c < dout; c++) gb[c] = beta == 0.0f ? 0.0f : gb[c] * beta;
        for (int r = 0; r < B; r++) {
            const float *row = g + (int64_t)r * dout;
            for (int c = 0; c < dout; c++) gb[c] += row[c];
        }
        if (i > 0) {  /* g_{i} = (g W_i^T) * (h_i > 0), from the weights before any step */
            float *gi = gs[i];
            if (dout <= NARROW)
                narrow_input_grad(B, din, dout, g, W[i] + wo, gi);
            else
                gemm_rm(0, 1, B, din, dout, 1.0f, g, dout, W[i] + wo, dout, 0.0f, gi, din);
            const float *h = hs[i];
            const int64_t n = (int64_t)B * din;
            for (int64_t j = 0; j < n; j++)
                if (!(h[j] > 0.0f)) gi[j] = 0.0f;
        }
    }
}

/* Backward pass of run k from g = d loss / d out (B x d[L]), with the momentum buffers
 * updated as buf = momentum * buf + grad, then SGD: p -= lr * buf. */
static void backward_sgd(int L, const int *d, int B, int k, float *const *W, float *const *b,
                         float *const *mW, float *const *mb, float **hs, float **gs, float lr,
                         float momentum) {
    stacked_grads(L, d, B, k, W, mW, mb, hs, gs, momentum);
    for (int i = 0; i < L; i++) {
        const int din = d[i], dout = d[i + 1];
        float *Wk = W[i] + (int64_t)k * din * dout, *bk = b[i] + (int64_t)k * dout;
        const float *mWk = mW[i] + (int64_t)k * din * dout, *mbk = mb[i] + (int64_t)k * dout;
        const int64_t n = (int64_t)din * dout;
        for (int64_t j = 0; j < n; j++) Wk[j] -= lr * mWk[j];
        for (int c = 0; c < dout; c++) bk[c] -= lr * mbk[c];
    }
}

/* Cross-entropy of B rows of A logits `out` against the choices `a`, weighted by w (NULL: all
 * 1): g = w inv_b (softmax - onehot(a)); *wlogp += sum_s w_s log softmax(out_s)[a_s].
 * Returns -2 when a choice is outside 0..A-1. */
static int softmax_xent(int B, int A, const float *out, const int64_t *a, const float *w,
                        float inv_b, float *g, double *wlogp) {
    double acc = 0.0;
    for (int s = 0; s < B; s++) {
        const float *o = out + (int64_t)s * A;
        float *gr = g + (int64_t)s * A;
        float mx = o[0];
        for (int c = 1; c < A; c++) mx = o[c] > mx ? o[c] : mx;
        float z = 0.0f;
        for (int c = 0; c < A; c++) z += expf(o[c] - mx);
        const float lz = mx + logf(z);
        const int64_t ai = a[s];
        if (ai < 0 || ai >= A) return -2;
        const float wv = w ? w[s] : 1.0f;
        acc += (double)wv * (o[ai] - lz);
        const float ws = wv * inv_b;
        for (int c = 0; c < A; c++) gr[c] = expf(o[c] - lz) * ws;
        gr[ai] -= ws;
    }
    *wlogp += acc;
    return 0;
}

static int setup(int L, const int *d, int B, float *work, float **hs, float **gs, float **out) {
    if (L < 1 || L > MAX_LAYERS || B < 1) return -1;
    float *p = work;
    for (int i = 1; i < L; i++) { hs[i] = p; p += (int64_t)B * d[i]; }
    for (int i = 1; i < L; i++) { gs[i] = p; p += (int64_t)B * d[i]; }
    *out = p; p += (int64_t)B * d[L];
    gs[L] = p;
    return 0;
}

/* mode 0: critic, loss 0.5 mean (v - y)^2 ... gradient (v - y) / B; R = v - y.
 * mode 1: gaussian actor, gradient -w (a - mu) inv_var / B (+ lam (mu - clamp(mu)) / B);
 *         R = a - mu, V = mu - clamp(mu, -1, 1) when lam != 0.
 * mode 2: discrete actor, gradient w (softmax - onehot(a)) / B; acc[k] -= sum w logp / B.
 * Returns 0, or -1 on bad arguments. */
int oprl_mlp_sgd_steps(int mode, int n_steps, int K, int B, int L, const int *d,
                       float *const *W, float *const *b, float *const *mW, float *const *mb,
                       const float *X, const float *Y, const int64_t *Yi, const float *Wt,
                       float *R, float *V, float *acc, float lr, float momentum, float inv_b,
                       float inv_var, float lam, float *work) {
    float *hs[MAX_LAYERS + 1], *gs[MAX_LAYERS + 1], *out;
    if (setup(L, d, B, work, hs, gs, &out) != 0) return -1;
    const int din = d[0], A = d[L];
    const float wscale = -inv_var * inv_b, vscale = lam * inv_b;
    for (int j = 0; j < n_steps; j++) {
        for (int k = 0; k < K; k++) {
            const int64_t row0 = ((int64_t)j * K + k) * B;  /* first sample of (step, run) */
            forward(L, d, B, k, W, b, X + row0 * din, hs, out);
            float *g = gs[L];
            if (mode == 0) {
                const float *y = Y + row0;
                float *r = R + row0;
                for (int s = 0; s < B; s++) {
                    const float diff = out[s] - y[s];
                    r[s] = diff;
                    g[s] = diff * inv_b;
                }
            } else if (mode == 1) {
                const float *a = Y + row0 * A;
                const float *w = Wt + row0;
                float *r = R + row0 * A;
                float *v = V ? V + row0 * A : 0;
                for (int s = 0; s < B; s++) {
                    const float ws = w[s] * wscale;
                    for (int c = 0; c < A; c++) {
                        const int64_t q = (int64_t)s * A + c;
                        const float res = a[q] - out[q];
                        r[q] = res;
                        float gq = res * ws;
                        if (v) {
                            const float mu = out[q];
                            const float cl = mu > 1.0f ? 1.0f : (mu < -1.0f ? -1.0f : mu);
                            const float viol = mu - cl;
                            v[q] = viol;
                            gq += viol * vscale;
                        }
                        g[q] = gq;
                    }
                }
            } else if (mode == 2) {
                double loss = 0.0;
                if (softmax_xent(B, A, out, Yi + row0, Wt + row0, inv_b, g, &loss) != 0)
                    return -2;
                acc[k] -= (float)(loss * inv_b);
            } else {
                return -1;
            }
            backward_sgd(L, d, B, k, W, b, mW, mb, hs, gs, lr, momentum);
        }
    }
    return 0;
}

/* Forward pass without gradients over n rows of K stacked MLPs (the value pass, relabelling).
 * Run k reads its rows at x + k * x_stride_k (x_stride_k = 0: one array shared by every run;
 * rows of d[0] floats, contiguous) and writes them at out + k * out_stride_k (rows of d[L]
 * floats). The (run, chunk of rows) tasks are shared by `threads` OpenMP threads (the BLAS runs
 * single-threaded inside each); work holds at least threads * 2 * min(n, chunk) *
 * max(d[1..L-1]) floats. */
int oprl_mlp_forward(int K, int64_t n, int L, const int *d, float *const *W, float *const *b,
                     const float *x, int64_t x_stride_k, float *out, int64_t out_stride_k,
                     float *work, int64_t chunk, int threads) {
    if (L < 1 || L > MAX_LAYERS || chunk < 1 || threads < 1) return -1;
    int wmax = 1;
    for (int i = 1; i < L; i++) wmax = d[i] > wmax ? d[i] : wmax;
    const int64_t n_chunks = (n + chunk - 1) / chunk, tasks = n_chunks * K;
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads) if (threads > 1)
    for (int64_t t = 0; t < tasks; t++) {
        int tid = 0;
#ifdef _OPENMP
        tid = omp_get_thread_num();
#endif
        float *bufs[2] = {work + (int64_t)tid * 2 * chunk * wmax,
                          work + (int64_t)tid * 2 * chunk * wmax + chunk * wmax};
        const int k = (int)(t / n_chunks);
        const int64_t r0 = (t % n_chunks) * chunk;
        const float *xk = x + (int64_t)k * x_stride_k;
        float *ok = out + (int64_t)k * out_stride_k;
        const int rows = (int)((n - r0) < chunk ? (n - r0) : chunk);
        const float *h = xk + r0 * d[0];
        for (int i = 0; i < L; i++) {
            const int din = d[i], dout = d[i + 1];
            const float *Wk = W[i] + (int64_t)k * din * dout;
            const float *bk = b[i] + (int64_t)k * dout;
            float *o = (i == L - 1) ? ok + r0 * dout : bufs[i & 1];
            if (dout <= NARROW)
                narrow_forward(rows, din, dout, h, Wk, o);
            else
                gemm_rm(0, 0, rows, dout, din, 1.0f, h, din, Wk, dout, 0.0f, o, dout);
            const int relu = i < L - 1;
            for (int r = 0; r < rows; r++) {
                float *row = o + (int64_t)r * dout;
                for (int c = 0; c < dout; c++) {
                    const float v = row[c] + bk[c];
                    row[c] = (relu && !(v > 0.0f)) ? 0.0f : v;
                }
            }
            h = o;
        }
    }
    return 0;
}


/* ---- torch.nn.Linear layout and Adam (behaviour cloning) -----------------------------------
 *
 * One MLP whose layers are torch.nn.Linear parameters as they are: weight (d[i+1], d[i]) and
 * bias (d[i+1]), trained in place with Adam whose moments are the torch optimiser's own state
 * tensors (exp_avg, exp_avg_sq), so a policy file or checkpoint taken afterwards is exactly
 * what torch's training would write (up to rounding). */

/* o (rows x dout) = h (rows x din) @ Wt^T + bias, Wt (dout x din) (torch.nn.Linear's weight);
 * relu applied when relu != 0. */
static void linear_forward(int rows, int din, int dout, const float *h, const float *Wt,
                           const float *bias, int relu, float *o) {
    if (dout <= NARROW) {
        for (int r = 0; r < rows; r++) {
            const float *hr = h + (int64_t)r * din;
            for (int c = 0; c < dout; c++) {
                const float *w = Wt + (int64_t)c * din;
                float s = 0.0f;
#pragma omp simd reduction(+ : s)
                for (int i = 0; i < din; i++) s += hr[i] * w[i];
                o[(int64_t)r * dout + c] = s;
            }
        }
    } else {
        gemm_rm(0, 1, rows, dout, din, 1.0f, h, din, Wt, din, 0.0f, o, dout);
    }
    for (int r = 0; r < rows; r++) {
        float *row = o + (int64_t)r * dout;
        for (int c = 0; c < dout; c++) {
            const float v = row[c] + bias[c];
            row[c] = (relu && !(v > 0.0f)) ? 0.0f : v;
        }
    }
}

/* Adam on one tensor, torch's arithmetic (torch._fused_adam_, no weight decay, amsgrad or
 * maximize): m = lerp(m, g, 1 - b1); v = b2 v + (1 - b2) g^2;
 * p -= (lr / bc1) m / (sqrt(v) / sqrt(bc2) + eps). */
static void adam_update(int64_t n, float *p, const float *g, float *m, float *v, double lr,
                        double beta1, double beta2, double eps, double step) {
    const double bc1 = 1.0 - pow(beta1, step), bc2 = 1.0 - pow(beta2, step);
    const float step_size = (float)(lr / bc1), bc2_sqrt = (float)sqrt(bc2);
    const float one_minus_b1 = (float)(1.0 - beta1), b2 = (float)beta2,
                one_minus_b2 = (float)(1.0 - beta2), e = (float)eps;
#pragma omp simd
    for (int64_t j = 0; j < n; j++) {
        const float gj = g[j];
        const float mj = m[j] + one_minus_b1 * (gj - m[j]);
        const float vj = b2 * v[j] + one_minus_b2 * gj * gj;
        m[j] = mj;
        v[j] = vj;
        p[j] -= step_size * mj / (sqrtf(vj) / bc2_sqrt + e);
    }
}

/* Gradients of one MLP in torch.nn.Linear layout (G[2i], G[2i+1]: layer i's weight and bias)
 * from gs[L] = d loss / d output, with hs[i] the inputs of layer i (gs[1..L-1]: scratch). */
static void linear_backward(int L, const int *d, int B, float *const *P, float *const *G,
                            float **hs, float **gs) {
    for (int i = L - 1; i >= 0; i--) {
        const int din = d[i], dout = d[i + 1];
        const float *gi1 = gs[i + 1], *h = hs[i], *Wt_ = P[2 * i];
        float *gW = G[2 * i], *gb = G[2 * i + 1];
        /* weight gradient (dout x din) = g^T h; bias gradient = column sums of g */
        if (dout <= NARROW) {
            for (int64_t q = 0; q < (int64_t)dout * din; q++) gW[q] = 0.0f;
            for (int r = 0; r < B; r++) {
                const float *hr = h + (int64_t)r * din;
                for (int c = 0; c < dout; c++) {
                    const float gv = gi1[(int64_t)r * dout + c];
                    float *row = gW + (int64_t)c * din;
#pragma omp simd
                    for (int q = 0; q < din; q++) row[q] += gv * hr[q];
                }
            }
        } else {
            gemm_rm(1, 0, dout, din, B, 1.0f, gi1, dout, h, din, 0.0f, gW, din);
        }
        for (int c = 0; c < dout; c++) gb[c] = 0.0f;
        for (int r = 0; r < B; r++) {
            const float *row = gi1 + (int64_t)r * dout;
            for (int c = 0; c < dout; c++) gb[c] += row[c];
        }
        if (i > 0) {  /* input gradient (B x din) = g W, masked by the ReLU */
            float *gi = gs[i];
            if (dout <= NARROW) {
                for (int r = 0; r < B; r++) {
                    float *o = gi + (int64_t)r * din;
                    for (int q = 0; q < din; q++) o[q] = 0.0f;
                    for (int c = 0; c < dout; c++) {
                        const float gv = gi1[(int64_t)r * dout + c];
                        const float *wr = Wt_ + (int64_t)c * din;
#pragma omp simd
                        for (int q = 0; q < din; q++) o[q] += gv * wr[q];
                    }
                }
            } else {
                gemm_rm(0, 0, B, din, dout, 1.0f, gi1, dout, Wt_, din, 0.0f, gi, din);
            }
            const int64_t nn = (int64_t)B * din;
            for (int64_t q = 0; q < nn; q++)
                if (!(h[q] > 0.0f)) gi[q] = 0.0f;
        }
    }
}

/* n_steps Adam steps of one MLP in torch.nn.Linear layout on behaviour cloning's loss:
 * mode 1 (gaussian, fixed std): the gradient of 0.5 inv_var |a - mu|^2 averaged over the batch,
 * mode 2 (discrete): cross-entropy. X (n, B, d[0]); Y (n, B, A) actions, or Yi (n, B) indices.
 * Wt (n, B) sample weights or NULL (all 1). P[2i], P[2i+1]: layer i's weight and bias; G: their
 * gradient buffers; M, V: Adam's exp_avg, exp_avg_sq; step: the Adam step count of the first
 * of these steps (torch's state["step"] after its increment). loss[j] receives step j's
 * sum over the batch of w |a - mu|^2 (mode 1) or -w log pi(a|s) (mode 2). */
int oprl_linear_adam_steps(int mode, int n_steps, int B, int L, const int *d, float *const *P,
                           float *const *G, float *const *M, float *const *V, const float *X,
                           const float *Y, const int64_t *Yi, const float *Wt, double *loss,
                           double lr, double beta1, double beta2, double eps, double step,
                           float inv_b, float inv_var, float *work) {
    float *hs[MAX_LAYERS + 1], *gs[MAX_LAYERS + 1], *out;
    if (setup(L, d, B, work, hs, gs, &out) != 0) return -1;
    const int A = d[L];
    for (int j = 0; j < n_steps; j++) {
        const float *x = X + (int64_t)j * B * d[0];
        hs[0] = (float *)x;
        for (int i = 0; i < L; i++)
            linear_forward(B, d[i], d[i + 1], hs[i], P[2 * i], P[2 * i + 1], i < L - 1,
                           i == L - 1 ? out : hs[i + 1]);
        float *g = gs[L];
        const float *w = Wt ? Wt + (int64_t)j * B : 0;
        double total = 0.0;
        if (mode == 1) {
            const float *a = Y + (int64_t)j * B * A;
            for (int s = 0; s < B; s++) {
                const float ws = w ? w[s] : 1.0f;
                for (int c = 0; c < A; c++) {
                    const int64_t q = (int64_t)s * A + c;
                    const float res = out[q] - a[q];
                    total += (double)ws * res * res;
                    g[q] = res * ws * inv_var * inv_b;
                }
            }
        } else if (mode == 2) {
            double wlogp = 0.0;
            if (softmax_xent(B, A, out, Yi + (int64_t)j * B, w, inv_b, g, &wlogp) != 0)
                return -2;
            total = -wlogp;
        } else {
            return -1;
        }
        if (loss) loss[j] = total;
        linear_backward(L, d, B, P, G, hs, gs);
        for (int i = 0; i < L; i++) {
            const int64_t nw = (int64_t)d[i] * d[i + 1];
            adam_update(nw, P[2 * i], G[2 * i], M[2 * i], V[2 * i], lr, beta1, beta2, eps,
                        step + j);
            adam_update(d[i + 1], P[2 * i + 1], G[2 * i + 1], M[2 * i + 1], V[2 * i + 1], lr,
                        beta1, beta2, eps, step + j);
        }
    }
    return 0;
}

/* ---- IQL (Kostrikov et al. 2021): one step of oprl_cli/rl/iql.py's update -------------------
 *
 * Continuous actions, float32. Twin critics Q (stacked layout, 2 members, on [s, a]) and their
 * Polyak targets QT; the value network V and the actor (a Gaussian with a tanh-squashed mean and
 * a learned, clamped log-std) in torch.nn.Linear layout. All losses from the current
 * parameters, one Adam step over every parameter (n_adam tensors in the optimiser's order,
 * their gradients at the same addresses as the per-network gradient pointers), then
 * QT <- QT + tau (Q - QT). hp: discount, reward_scale, expectile, beta, exp_adv_max,
 * log_std_min, log_std_max, tau, lr, beta1, beta2, eps, step (the Adam step after its
 * increment). metrics: v_loss, q_loss, actor_loss, mean of min QT. */

static void linear_net_forward(int L, const int *d, int B, float *const *P, const float *x,
                               float **hs, float *out) {
    hs[0] = (float *)x;
    for (int i = 0; i < L; i++)
        linear_forward(B, d[i], d[i + 1], hs[i], P[2 * i], P[2 * i + 1], i < L - 1,
                       i == L - 1 ? out : hs[i + 1]);
}

int oprl_iql_step(int B, int dobs, int dact, int LQ, const int *dq, float *const *QW,
                  float *const *Qb, float *const *QTW, float *const *QTb, float *const *GQW,
                  float *const *GQb, int LV, const int *dv, float *const *VP, float *const *GVP,
                  int LA, const int *dA, float *const *AP, float *const *GAP, float *log_std,
                  float *g_log_std, int n_adam, float *const *AdP, float *const *AdG,
                  float *const *AdM, float *const *AdV, const int64_t *AdN, const float *obs,
                  const float *act, const float *next_obs, const float *rew, const float *done,
                  const double *hp, double *metrics, float *work) {
    if (dq[0] != dobs + dact || dq[LQ] != 1 || dv[0] != dobs || dv[LV] != 1 || dA[0] != dobs ||
        dA[LA] != dact)
        return -1;
    const float discount = (float)hp[0], rscale = (float)hp[1], expectile = (float)hp[2],
                beta = (float)hp[3], max_w = (float)hp[4], ls_min = (float)hp[5],
                ls_max = (float)hp[6], tau = (float)hp[7];
    const float inv_b = 1.0f / (float)B;
    float *hq[MAX_LAYERS + 1], *gq[MAX_LAYERS + 1], *oq;
    float *hv[MAX_LAYERS + 1], *gv[MAX_LAYERS + 1], *ov;
    float *ha[MAX_LAYERS + 1], *ga[MAX_LAYERS + 1], *oa;
    float *p = work;
    float *sa = p; p += (int64_t)B * (dobs + dact);
    float *qt = p; p += B;
    float *target = p; p += B;
    float *adv = p; p += B;
    if (setup(LQ, dq, B, p, hq, gq, &oq) != 0) return -1;
    p += oprl_workspace_floats(LQ, dq, B);
    if (setup(LV, dv, B, p, hv, gv, &ov) != 0) return -1;
    p += oprl_workspace_floats(LV, dv, B);
    if (setup(LA, dA, B, p, ha, ga, &oa) != 0) return -1;
    for (int r = 0; r < B; r++) {
        memcpy(sa + (int64_t)r * (dobs + dact), obs + (int64_t)r * dobs, sizeof(float) * dobs);
        memcpy(sa + (int64_t)r * (dobs + dact) + dobs, act + (int64_t)r * dact,
               sizeof(float) * dact);
    }
    /* target critics: min over the twins */
    for (int k = 0; k < 2; k++) {
        forward(LQ, dq, B, k, QTW, QTb, sa, hq, oq);
        for (int r = 0; r < B; r++) qt[r] = k == 0 ? oq[r] : (oq[r] < qt[r] ? oq[r] : qt[r]);
    }
    /* V(s') -> the critics' target */
    linear_net_forward(LV, dv, B, VP, next_obs, hv, ov);
    for (int r = 0; r < B; r++) target[r] = rscale * rew[r] + discount * (1.0f - done[r]) * ov[r];
    /* V(s): expectile regression towards min QT */
    linear_net_forward(LV, dv, B, VP, obs, hv, ov);
    double v_loss = 0.0, q_loss = 0.0, a_loss = 0.0, q_mean = 0.0;
    for (int r = 0; r < B; r++) {
        const float u = qt[r] - ov[r];
        const float w = u > 0.0f ? expectile : 1.0f - expectile;
        adv[r] = u;
        v_loss += (double)w * u * u;
        gv[LV][r] = -2.0f * w * u * inv_b;
        q_mean += qt[r];
    }
    linear_backward(LV, dv, B, VP, GVP, hv, gv);
    /* twin critics: MSE to the target, averaged over both members */
    for (int k = 0; k < 2; k++) {
        forward(LQ, dq, B, k, QW, Qb, sa, hq, oq);
        for (int r = 0; r < B; r++) {
            const float e = oq[r] - target[r];
            q_loss += (double)e * e;
            gq[LQ][r] = e * inv_b;  /* d/dq of mean over 2B terms of e^2: 2 e / (2 B) */
        }
        stacked_grads(LQ, dq, B, k, QW, GQW, GQb, hq, gq, 0.0f);
    }
    /* actor: -mean(min(exp(beta adv), max_w) log pi(a|s)), mu = tanh(net(s)) */
    linear_net_forward(LA, dA, B, AP, obs, ha, oa);
    float ls[64], inv_var[64], in_range[64];
    if (dact > 64) return -1;
    for (int c = 0; c < dact; c++) {
        const float l = log_std[c];
        ls[c] = l < ls_min ? ls_min : (l > ls_max ? ls_max : l);
        in_range[c] = (l >= ls_min && l <= ls_max) ? 1.0f : 0.0f;
        inv_var[c] = expf(-2.0f * ls[c]);
        g_log_std[c] = 0.0f;
    }
    const float half_log_2pi = 0.91893853320467274f;
    for (int r = 0; r < B; r++) {
        float ew = expf(beta * adv[r]);
        ew = ew < max_w ? ew : max_w;
        const float cw = ew * inv_b;
        double logp = 0.0;
        for (int c = 0; c < dact; c++) {
            const int64_t q = (int64_t)r * dact + c;
            const float mu = tanhf(oa[q]);
            const float res = act[q] - mu;
            const float z2 = res * res * inv_var[c];
            logp += -0.5 * z2 - ls[c] - half_log_2pi;
            /* d loss / d pre-tanh = -cw (a - mu) / var * (1 - mu^2) */
            ga[LA][q] = -cw * res * inv_var[c] * (1.0f - mu * mu);
            g_log_std[c] += -cw * (z2 - 1.0f);
        }
        a_loss -= (double)ew * logp;
    }
    for (int c = 0; c < dact; c++) g_log_std[c] *= in_range[c];
    linear_backward(LA, dA, B, AP, GAP, ha, ga);
    /* one Adam step over every parameter, then the targets */
    for (int t = 0; t < n_adam; t++)
        adam_update(AdN[t], AdP[t], AdG[t], AdM[t], AdV[t], hp[8], hp[9], hp[10], hp[11], hp[12]);
    for (int i = 0; i < LQ; i++) {
        const int64_t nw = 2 * (int64_t)dq[i] * dq[i + 1], nb = 2 * (int64_t)dq[i + 1];
        for (int64_t j = 0; j < nw; j++) QTW[i][j] += tau * (QW[i][j] - QTW[i][j]);
        for (int64_t j = 0; j < nb; j++) QTb[i][j] += tau * (Qb[i][j] - QTb[i][j]);
    }
    metrics[0] = v_loss / B;
    metrics[1] = q_loss / (2.0 * B);
    metrics[2] = a_loss / B;
    metrics[3] = q_mean / B;
    return 0;
}
