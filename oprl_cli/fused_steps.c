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

int oprl_abi_version(void) { return 5; }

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
/* o (rows x dout) = h (rows x din) @ W (din x dout) + bias, ReLU'd when relu != 0, for
 * din <= NARROW: one pass writing each output once, where the BLAS would run a product with an
 * inner size of a few at a fraction of its rate and a second pass would add the bias. */
static void narrow_input_forward(int rows, int din, int dout, const float *h, const float *W,
                                 const float *bias, int relu, float *o) {
    for (int r = 0; r < rows; r++) {
        const float *hr = h + (int64_t)r * din;
        float *orow = o + (int64_t)r * dout;
#pragma omp simd
        for (int c = 0; c < dout; c++) orow[c] = bias[c];
        for (int i = 0; i < din; i++) {
            const float hv = hr[i];
            const float *wi = W + (int64_t)i * dout;
#pragma omp simd
            for (int c = 0; c < dout; c++) orow[c] += hv * wi[c];
        }
        if (relu) {
#pragma omp simd
            for (int c = 0; c < dout; c++) orow[c] = orow[c] > 0.0f ? orow[c] : 0.0f;
        }
    }
}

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
            const int relu = i < L - 1;
            if (din <= NARROW && dout > NARROW) {  /* a few inputs (the features): one pass */
                narrow_input_forward(rows, din, dout, h, Wk, bk, relu, o);
                h = o;
                continue;
            }
            if (dout <= NARROW)
                narrow_forward(rows, din, dout, h, Wk, o);
            else
                gemm_rm(0, 0, rows, dout, din, 1.0f, h, din, Wk, dout, 0.0f, o, dout);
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

/* Polyak averaging of stacked twin networks' targets: T <- T + tau (S - T), torch's lerp_ */
static void polyak_twins(int L, const int *d, float *const *SW, float *const *Sb,
                         float *const *TW, float *const *Tb, float tau) {
    for (int i = 0; i < L; i++) {
        const int64_t nw = 2 * (int64_t)d[i] * d[i + 1], nb = 2 * (int64_t)d[i + 1];
        for (int64_t j = 0; j < nw; j++) TW[i][j] += tau * (SW[i][j] - TW[i][j]);
        for (int64_t j = 0; j < nb; j++) Tb[i][j] += tau * (Sb[i][j] - Tb[i][j]);
    }
}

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
    polyak_twins(LQ, dq, QW, Qb, QTW, QTb, tau);
    metrics[0] = v_loss / B;
    metrics[1] = q_loss / (2.0 * B);
    metrics[2] = a_loss / B;
    metrics[3] = q_mean / B;
    return 0;
}

/* ---- CQL (Kumar et al. 2020): one step of oprl_cli/rl/cql.py's update ----------------------
 *
 * Continuous actions, float32. A tanh-Gaussian actor (torch.nn.Linear layout; its last layer
 * gives the mean and the raw log-std of each action dimension), twin critics Q on [s, a]
 * (stacked layout, 2 members) and their Polyak targets QT, the entropy temperature log_alpha
 * and the Lagrange multiplier log_alpha_prime. The random draws are the caller's, made as the
 * torch step makes them (so both give the same numbers): eps (N+1, 2B, A) standard normal, the
 * actor's noise at [s; s'], and urand (N, B, A) uniform in [-1, 1), the penalty's uniform
 * actions. Every loss from the current parameters, then one Adam step over the n_adam tensors
 * given (each with its own learning rate: the parameter groups'), then QT <- QT + tau (Q - QT).
 *
 * hp: 0 discount, 1 reward_scale, 2 tau, 3 target_entropy, 4 min_q_weight, 5 cql_temperature,
 * 6 lagrange_threshold (< 0: off), 7 log_std_min, 8 log_std_max, 9 auto_alpha (0/1),
 * 10 deterministic_backup (0/1), 11 beta1, 12 beta2, 13 eps, 14 step (the Adam step after its
 * increment), 15 chunk_rows (critic inputs per chunk of the penalty's evaluation).
 * metrics: q_loss (sum over the twins of the TD MSE), cql_gap (mean over the twins), actor_loss,
 * alpha, q (mean Q of the data's actions). */

#define LOG_2PI_F 1.8378770664093453f
#define LOG_2_F 0.69314718055994531f

static inline float softplus_f(float x) { return x > 20.0f ? x : log1pf(expf(x)); }

/* log(1 - tanh(u)^2) as oprl_cli.rl.nets._log1m_tanh2 computes it */
static inline float log1m_tanh2_f(float u) {
    return 2.0f * (LOG_2_F - u - softplus_f(-2.0f * u));
}

/* gin (B x d[0]) = d loss / d input of stacked run k from gs[L], without weight gradients
 * (hs as forward left them; gs[1..L-1]: scratch). */
static void stacked_input_grad(int L, const int *d, int B, int k, float *const *W, float **hs,
                               float **gs, float *gin) {
    for (int i = L - 1; i >= 0; i--) {
        const int din = d[i], dout = d[i + 1];
        const float *Wk = W[i] + (int64_t)k * din * dout, *g = gs[i + 1];
        float *gi = i > 0 ? gs[i] : gin;
        if (dout <= NARROW)
            narrow_input_grad(B, din, dout, g, Wk, gi);
        else
            gemm_rm(0, 1, B, din, dout, 1.0f, g, dout, Wk, dout, 0.0f, gi, din);
        if (i > 0) {
            const float *h = hs[i];
            const int64_t n = (int64_t)B * din;
            for (int64_t j = 0; j < n; j++)
                if (!(h[j] > 0.0f)) gi[j] = 0.0f;
        }
    }
}

static int cql_chunk_states(int B, int N, int chunk_rows) {
    const int K = 3 * N + 1;
    int per = chunk_rows / K;
    if (per < 1) per = 1;
    return per < B ? per : B;
}

int64_t oprl_cql_workspace_floats(int B, int dobs, int dact, int N, int LQ, const int *dq,
                                  int LA, const int *dA, int chunk_rows) {
    const int D = dobs + dact, K = 3 * N + 1, per = cql_chunk_states(B, N, chunk_rows);
    const int64_t R = (int64_t)K * per;
    int64_t n = 2 * (int64_t)B * dobs;                       /* [s; s'] */
    n += oprl_workspace_floats(LA, dA, 2 * B);               /* actor */
    n += (int64_t)(N + 1) * 2 * B * (dact + 1);              /* sampled actions, log-probs */
    n += 3 * (int64_t)B * D + (int64_t)B;                    /* [s, a~], two input grads, target */
    n += 2 * oprl_workspace_floats(LQ, dq, B);               /* both critics on B rows */
    n += R * D + R + oprl_workspace_floats(LQ, dq, (int)R);  /* a chunk of the penalty */
    return n;
}

int oprl_cql_step(int B, int dobs, int dact, int N, int LQ, const int *dq, float *const *QW,
                  float *const *Qb, float *const *QTW, float *const *QTb, float *const *GQW,
                  float *const *GQb, int LA, const int *dA, float *const *AP, float *const *GAP,
                  float *log_alpha, float *g_log_alpha, float *log_alpha_prime,
                  float *g_log_alpha_prime, int n_adam, float *const *AdP, float *const *AdG,
                  float *const *AdM, float *const *AdV, const int64_t *AdN, const double *AdLR,
                  const float *obs, const float *act, const float *next_obs, const float *rew,
                  const float *done, const float *eps, const float *urand, const double *hp,
                  double *metrics, float *work) {
    const int A = dact, D = dobs + dact, K = 3 * N + 1, B2 = 2 * B;
    if (N < 1 || B < 1 || dq[0] != D || dq[LQ] != 1 || dA[0] != dobs || dA[LA] != 2 * A ||
        LQ < 1 || LQ > MAX_LAYERS || LA < 1 || LA > MAX_LAYERS)
        return -1;
    const float discount = (float)hp[0], rscale = (float)hp[1], tau = (float)hp[2],
                target_entropy = (float)hp[3], mqw = (float)hp[4], temp = (float)hp[5],
                threshold = (float)hp[6], ls_min = (float)hp[7], ls_max = (float)hp[8];
    const int auto_alpha = hp[9] != 0.0, det_backup = hp[10] != 0.0, lagrange = hp[6] >= 0.0;
    const int per = cql_chunk_states(B, N, (int)hp[15]);
    const int64_t R = (int64_t)K * per;
    const float inv_b = 1.0f / (float)B;
    if (!(temp > 0.0f)) return -1;

    float *ha[MAX_LAYERS + 1], *ga[MAX_LAYERS + 1], *oa;
    float *hq0[MAX_LAYERS + 1], *gq0[MAX_LAYERS + 1], *oq0;
    float *hq1[MAX_LAYERS + 1], *gq1[MAX_LAYERS + 1], *oq1;
    float *hc[MAX_LAYERS + 1], *gc[MAX_LAYERS + 1], *oc;
    float *p = work;
    float *obs2 = p; p += 2 * (int64_t)B * dobs;
    if (setup(LA, dA, B2, p, ha, ga, &oa) != 0) return -1;
    p += oprl_workspace_floats(LA, dA, B2);
    float *acts = p; p += (int64_t)(N + 1) * B2 * A;
    float *logps = p; p += (int64_t)(N + 1) * B2;
    float *sa = p; p += (int64_t)B * D;
    float *gin0 = p; p += (int64_t)B * D;
    float *gin1 = p; p += (int64_t)B * D;
    float *target = p; p += B;
    if (setup(LQ, dq, B, p, hq0, gq0, &oq0) != 0) return -1;
    p += oprl_workspace_floats(LQ, dq, B);
    if (setup(LQ, dq, B, p, hq1, gq1, &oq1) != 0) return -1;
    p += oprl_workspace_floats(LQ, dq, B);
    float *X = p; p += R * D;
    float *logd = p; p += R;
    if (setup(LQ, dq, (int)R, p, hc, gc, &oc) != 0) return -1;

    /* the actor at [s; s'] once, N + 1 reparameterised samples per state */
    memcpy(obs2, obs, sizeof(float) * (size_t)B * dobs);
    memcpy(obs2 + (int64_t)B * dobs, next_obs, sizeof(float) * (size_t)B * dobs);
    linear_net_forward(LA, dA, B2, AP, obs2, ha, oa);
    for (int k = 0; k <= N; k++) {
        for (int r = 0; r < B2; r++) {
            const float *o = oa + (int64_t)r * 2 * A;
            const int64_t q = ((int64_t)k * B2 + r) * A;
            float lp = 0.0f;
            for (int c = 0; c < A; c++) {
                const float lraw = o[A + c];
                const float ls = lraw < ls_min ? ls_min : (lraw > ls_max ? ls_max : lraw);
                const float e = eps[q + c];
                const float u = o[c] + expf(ls) * e;
                acts[q + c] = tanhf(u);
                lp += -0.5f * e * e - ls - 0.5f * LOG_2PI_F - log1m_tanh2_f(u);
            }
            logps[(int64_t)k * B2 + r] = lp;
        }
    }
    const float alpha = expf(*log_alpha);

    /* actor loss mean(alpha log pi(a~|s) - min_i Q_i(s, a~)), a~ the first sample at s; the
     * critics' weights get no gradient from it */
    for (int r = 0; r < B; r++) {
        memcpy(sa + (int64_t)r * D, obs + (int64_t)r * dobs, sizeof(float) * dobs);
        memcpy(sa + (int64_t)r * D + dobs, acts + (int64_t)r * A, sizeof(float) * A);
    }
    forward(LQ, dq, B, 0, QW, Qb, sa, hq0, oq0);
    forward(LQ, dq, B, 1, QW, Qb, sa, hq1, oq1);
    double a_loss = 0.0;
    for (int r = 0; r < B; r++) {
        const int first = !(oq1[r] < oq0[r]);
        const float qmin = first ? oq0[r] : oq1[r];
        a_loss += (double)alpha * logps[r] - qmin;
        gq0[LQ][r] = first ? -inv_b : 0.0f;
        gq1[LQ][r] = first ? 0.0f : -inv_b;
    }
    stacked_input_grad(LQ, dq, B, 0, QW, hq0, gq0, gin0);
    stacked_input_grad(LQ, dq, B, 1, QW, hq1, gq1, gin1);
    const float g_logp = alpha * inv_b;
    double logp_sum = 0.0;
    for (int r = 0; r < B; r++) {
        const float *o = oa + (int64_t)r * 2 * A;
        float *g = ga[LA] + (int64_t)r * 2 * A;
        logp_sum += logps[r];
        for (int c = 0; c < A; c++) {
            const float lraw = o[A + c];
            const float ls = lraw < ls_min ? ls_min : (lraw > ls_max ? ls_max : lraw);
            const float a = acts[(int64_t)r * A + c], e = eps[(int64_t)r * A + c];
            const int64_t q = (int64_t)r * D + dobs + c;
            const float g_a = gin0[q] + gin1[q];
            /* u = mu + std eps, a = tanh(u), d logp / d u = 2 tanh(u), d logp / d ls = -1 */
            const float g_u = g_a * (1.0f - a * a) + g_logp * 2.0f * a;
            g[c] = g_u;
            g[A + c] = (lraw >= ls_min && lraw <= ls_max) ? g_u * expf(ls) * e - g_logp : 0.0f;
        }
    }
    linear_backward(LA, dA, B, AP, GAP, ha, ga);  /* the first B rows: the states s */
    *g_log_alpha = auto_alpha ? (float)(-(logp_sum / B + target_entropy)) : 0.0f;

    /* the critics' target: min_i QT_i(s', a'), a' the first sample at s' */
    for (int r = 0; r < B; r++) {
        memcpy(sa + (int64_t)r * D, next_obs + (int64_t)r * dobs, sizeof(float) * dobs);
        memcpy(sa + (int64_t)r * D + dobs, acts + ((int64_t)B + r) * A, sizeof(float) * A);
    }
    forward(LQ, dq, B, 0, QTW, QTb, sa, hq0, oq0);
    forward(LQ, dq, B, 1, QTW, QTb, sa, hq1, oq1);
    for (int r = 0; r < B; r++) {
        float tq = oq1[r] < oq0[r] ? oq1[r] : oq0[r];
        if (!det_backup) tq -= alpha * logps[B + r];
        target[r] = rscale * rew[r] + discount * (1.0f - done[r]) * tq;
    }

    /* critics: TD + weight * (T logsumexp_k((Q(s, a_k) - log mu(a_k)) / T) - Q(s, a)), the
     * K - 1 = 3N sampled actions uniform, pi(.|s) and pi(.|s') (all at s), over chunks of
     * states; row j * n + i of a chunk is state s0 + i's j-th input (j = 0: the data's action) */
    const float ap_raw = expf(*log_alpha_prime);
    const float ap = ap_raw < 0.0f ? 0.0f : (ap_raw > 1e6f ? 1e6f : ap_raw);
    const float weight = lagrange ? ap * mqw : mqw;
    const float unif_logd = -(float)A * LOG_2_F;
    double td[2] = {0.0, 0.0}, gap[2] = {0.0, 0.0}, q_sum = 0.0;
    for (int s0 = 0; s0 < B; s0 += per) {
        const int n = s0 + per <= B ? per : B - s0;
        const int rows = K * n;
        for (int j = 0; j < K; j++) {
            for (int i = 0; i < n; i++) {
                const int s = s0 + i;
                float *x = X + ((int64_t)j * n + i) * D;
                const float *a;
                float ld = 0.0f;
                if (j == 0) {
                    a = act + (int64_t)s * A;
                } else if (j <= N) {
                    a = urand + ((int64_t)(j - 1) * B + s) * A;
                    ld = unif_logd;
                } else if (j <= 2 * N) {
                    const int64_t t = (int64_t)(j - N) * B2 + s;
                    a = acts + t * A;
                    ld = logps[t];
                } else {
                    const int64_t t = (int64_t)(j - 2 * N) * B2 + B + s;
                    a = acts + t * A;
                    ld = logps[t];
                }
                memcpy(x, obs + (int64_t)s * dobs, sizeof(float) * dobs);
                memcpy(x + dobs, a, sizeof(float) * A);
                logd[(int64_t)j * n + i] = ld;
            }
        }
        for (int e = 0; e < 2; e++) {
            forward(LQ, dq, rows, e, QW, Qb, X, hc, oc);
            float *g = gc[LQ];
            for (int i = 0; i < n; i++) {
                const float qd = oc[i];
                float mx = -INFINITY;
                for (int j = 1; j < K; j++) {
                    const float v = (oc[(int64_t)j * n + i] - logd[(int64_t)j * n + i]) / temp;
                    mx = v > mx ? v : mx;
                }
                float z = 0.0f;
                for (int j = 1; j < K; j++)
                    z += expf((oc[(int64_t)j * n + i] - logd[(int64_t)j * n + i]) / temp - mx);
                const float lse = mx + logf(z);
                const float err = qd - target[s0 + i];
                gap[e] += (double)temp * lse - qd;
                td[e] += (double)err * err;
                q_sum += qd;
                g[i] = 2.0f * err * inv_b - weight * inv_b;
                for (int j = 1; j < K; j++) {
                    const int64_t q = (int64_t)j * n + i;
                    g[q] = weight * inv_b * expf((oc[q] - logd[q]) / temp - lse);
                }
            }
            stacked_grads(LQ, dq, rows, e, QW, GQW, GQb, hc, gc, s0 == 0 ? 0.0f : 1.0f);
        }
    }
    for (int e = 0; e < 2; e++) { td[e] /= B; gap[e] /= B; }
    if (lagrange) {  /* -(alpha' mqw (gap - threshold)).mean() over the twins */
        const float g_ap = -mqw * (float)(0.5 * ((gap[0] - threshold) + (gap[1] - threshold)));
        *g_log_alpha_prime = (ap_raw >= 0.0f && ap_raw <= 1e6f) ? g_ap * ap_raw : 0.0f;
    } else {
        *g_log_alpha_prime = 0.0f;
    }

    /* one Adam step over every parameter given, then the targets */
    for (int t = 0; t < n_adam; t++)
        adam_update(AdN[t], AdP[t], AdG[t], AdM[t], AdV[t], AdLR[t], hp[11], hp[12], hp[13],
                    hp[14]);
    polyak_twins(LQ, dq, QW, Qb, QTW, QTb, tau);
    metrics[0] = td[0] + td[1];
    metrics[1] = 0.5 * (gap[0] + gap[1]);
    metrics[2] = a_loss / B;
    metrics[3] = alpha;
    metrics[4] = q_sum / (2.0 * B);
    return 0;
}

/* ---- BCQ (Fujimoto et al. 2019): one step of oprl_cli/rl/bcq.py's update --------------------
 *
 * Continuous actions, float32. The VAE's encoder E ([s, a] -> mean, raw log-std of the latent)
 * and decoder G ([s, z] -> tanh action), the perturbation network P and its Polyak target PT
 * ([s, a] -> a + phi tanh(.), clipped to [-1, 1]) in torch.nn.Linear layout; twin critics Q and
 * their targets QT in the stacked layout. The random draws are the caller's, in the torch step's
 * order: n1 (B, Lz) the VAE's reparameterisation noise, n2 (B n, Lz) the latents decoded at s'
 * (row r n + k: state r), n3 (B, Lz) those decoded at s for the perturbation loss (n2 and n3 not
 * yet clipped to [-0.5, 0.5]). All losses from the current parameters, one Adam step over the
 * n_adam tensors given, then QT, PT <- lerp towards Q, P by tau.
 *
 * hp: 0 discount, 1 tau, 2 lmbda, 3 phi, 4 kl_weight, 5 lr, 6 beta1, 7 beta2, 8 eps, 9 step.
 * metrics: vae_loss, q_loss, actor_loss, q. */

static int64_t net_floats(int L, const int *d, int rows) { return oprl_workspace_floats(L, d, rows); }

int64_t oprl_bcq_workspace_floats(int B, int dobs, int dact, int Lz, int n, int LE,
                                  const int *dE, int LG, const int *dG, int LP, const int *dP,
                                  int LQ, const int *dq) {
    const int64_t R2 = (int64_t)B * n;
    const int64_t w = dobs + (dact > Lz ? dact : Lz);
    int64_t t = net_floats(LG, dG, (int)R2);
    if (net_floats(LP, dP, (int)R2) > t) t = net_floats(LP, dP, (int)R2);
    if (net_floats(LQ, dq, (int)R2) > t) t = net_floats(LQ, dq, (int)R2);
    return t + R2 * w + R2 * dact + R2                            /* target pass, inputs, a', soft */
           + 3 * (int64_t)B * w + (int64_t)B * dact + (int64_t)B  /* [s, .] inputs, grads, target */
           + net_floats(LE, dE, B) + net_floats(LG, dG, B) + net_floats(LP, dP, B) +
           net_floats(LQ, dq, B);
}

/* gin (B x d[0]) = gs[1] W0, the input gradient of layer 0 of a torch.nn.Linear-layout MLP after
 * linear_backward left gs[1] = d loss / d (layer 0's output) */
static void linear_input_grad0(int B, const int *d, float *const *P, float **gs, float *gin) {
    gemm_rm(0, 0, B, d[0], d[1], 1.0f, gs[1], d[1], P[0], d[0], 0.0f, gin, d[0]);
}

static void concat_rows(int rows, int da, const float *a, int rep, int db, const float *b,
                        float *out) {
    /* out row r = [a[r / rep], b[r]] */
    for (int r = 0; r < rows; r++) {
        float *o = out + (int64_t)r * (da + db);
        memcpy(o, a + (int64_t)(r / rep) * da, sizeof(float) * da);
        memcpy(o + da, b + (int64_t)r * db, sizeof(float) * db);
    }
}

int oprl_bcq_step(int B, int dobs, int dact, int Lz, int n, int LE, const int *dE,
                  float *const *EP, float *const *GEP, int LG, const int *dG, float *const *GP,
                  float *const *GGP, int LP, const int *dP, float *const *PP, float *const *GPP,
                  float *const *PTP, int LQ, const int *dq, float *const *QW, float *const *Qb,
                  float *const *QTW, float *const *QTb, float *const *GQW, float *const *GQb,
                  int n_adam, float *const *AdP, float *const *AdG, float *const *AdM,
                  float *const *AdV, const int64_t *AdN, const float *obs, const float *act,
                  const float *next_obs, const float *rew, const float *done, const float *n1,
                  const float *n2, const float *n3, const double *hp, double *metrics,
                  float *work) {
    const int A = dact, D = dobs;
    if (B < 1 || n < 1 || dE[0] != D + A || dE[LE] != 2 * Lz || dG[0] != D + Lz ||
        dG[LG] != A || dP[0] != D + A || dP[LP] != A || dq[0] != D + A || dq[LQ] != 1 ||
        LE < 1 || LG < 1 || LP < 1 || LQ < 1 || LE > MAX_LAYERS || LG > MAX_LAYERS ||
        LP > MAX_LAYERS || LQ > MAX_LAYERS)
        return -1;
    const float discount = (float)hp[0], tau = (float)hp[1], lmbda = (float)hp[2],
                phi = (float)hp[3], klw = (float)hp[4];
    const int R2 = B * n;
    const int w = D + (A > Lz ? A : Lz);
    float *hs[MAX_LAYERS + 1], *gs[MAX_LAYERS + 1], *o;  /* the target pass (R2 rows) */
    float *he[MAX_LAYERS + 1], *ge[MAX_LAYERS + 1], *oe;
    float *hg[MAX_LAYERS + 1], *gg[MAX_LAYERS + 1], *og;
    float *hp_[MAX_LAYERS + 1], *gp[MAX_LAYERS + 1], *op;
    float *hq[MAX_LAYERS + 1], *gq[MAX_LAYERS + 1], *oq;
    float *p = work;
    int64_t t = net_floats(LG, dG, R2);
    if (net_floats(LP, dP, R2) > t) t = net_floats(LP, dP, R2);
    if (net_floats(LQ, dq, R2) > t) t = net_floats(LQ, dq, R2);
    float *tws = p; p += t;
    float *xin = p; p += (int64_t)R2 * w;
    float *anext = p; p += (int64_t)R2 * A;
    float *soft = p; p += R2;
    float *in1 = p; p += (int64_t)B * w;
    float *in2 = p; p += (int64_t)B * w;
    float *gin = p; p += (int64_t)B * w;
    float *ab = p; p += (int64_t)B * A;
    float *target = p; p += B;
    if (setup(LE, dE, B, p, he, ge, &oe) != 0) return -1;
    p += net_floats(LE, dE, B);
    if (setup(LG, dG, B, p, hg, gg, &og) != 0) return -1;
    p += net_floats(LG, dG, B);
    if (setup(LP, dP, B, p, hp_, gp, &op) != 0) return -1;
    p += net_floats(LP, dP, B);
    if (setup(LQ, dq, B, p, hq, gq, &oq) != 0) return -1;
    const float inv_b = 1.0f / (float)B;

    /* the VAE: rec = mean (G(s, z) - a)^2, z = mean + std n1; kl = -0.5 mean(1 + 2 ls - m^2 -
     * e^(2 ls)), ls = clamp(raw, -4, 15) */
    concat_rows(B, D, obs, 1, A, act, in1);
    linear_net_forward(LE, dE, B, EP, in1, he, oe);
    for (int r = 0; r < B; r++) {
        float *x = in2 + (int64_t)r * (D + Lz);
        memcpy(x, obs + (int64_t)r * D, sizeof(float) * D);
        for (int l = 0; l < Lz; l++) {
            const float m = oe[(int64_t)r * 2 * Lz + l], raw = oe[(int64_t)r * 2 * Lz + Lz + l];
            const float ls = raw < -4.0f ? -4.0f : (raw > 15.0f ? 15.0f : raw);
            x[D + l] = m + expf(ls) * n1[(int64_t)r * Lz + l];
        }
    }
    linear_net_forward(LG, dG, B, GP, in2, hg, og);
    double rec = 0.0, kl = 0.0;
    const float inv_ba = 1.0f / ((float)B * A), inv_bl = 1.0f / ((float)B * Lz);
    for (int64_t q = 0; q < (int64_t)B * A; q++) {
        const float y = tanhf(og[q]), e = y - act[q];
        rec += (double)e * e;
        gg[LG][q] = 2.0f * e * inv_ba * (1.0f - y * y);
    }
    linear_backward(LG, dG, B, GP, GGP, hg, gg);
    linear_input_grad0(B, dG, GP, gg, gin);  /* d loss / d [s, z] */
    for (int r = 0; r < B; r++) {
        float *g = ge[LE] + (int64_t)r * 2 * Lz;
        for (int l = 0; l < Lz; l++) {
            const float m = oe[(int64_t)r * 2 * Lz + l], raw = oe[(int64_t)r * 2 * Lz + Lz + l];
            const float ls = raw < -4.0f ? -4.0f : (raw > 15.0f ? 15.0f : raw);
            const float e2 = expf(2.0f * ls);
            kl += 1.0 + 2.0 * ls - (double)m * m - e2;
            const float gz = gin[(int64_t)r * (D + Lz) + D + l];
            g[l] = gz + klw * m * inv_bl;
            g[Lz + l] = (raw >= -4.0f && raw <= 15.0f)
                            ? gz * expf(ls) * n1[(int64_t)r * Lz + l] + klw * (e2 - 1.0f) * inv_bl
                            : 0.0f;
        }
    }
    linear_backward(LE, dE, B, EP, GEP, he, ge);
    const double vae_loss = rec / ((double)B * A) + klw * (-0.5 * kl / ((double)B * Lz));

    /* the critics' target: max over n perturbed decodings at s' of lmbda min + (1 - lmbda) max
     * of the target critics */
    float *ht[MAX_LAYERS + 1], *gt[MAX_LAYERS + 1];
    if (setup(LG, dG, R2, tws, ht, gt, &o) != 0) return -1;
    for (int r = 0; r < R2; r++) {
        float *x = xin + (int64_t)r * (D + Lz);
        memcpy(x, next_obs + (int64_t)(r / n) * D, sizeof(float) * D);
        for (int l = 0; l < Lz; l++) {
            const float z = n2[(int64_t)r * Lz + l];
            x[D + l] = z < -0.5f ? -0.5f : (z > 0.5f ? 0.5f : z);
        }
    }
    linear_net_forward(LG, dG, R2, GP, xin, ht, o);
    for (int64_t q = 0; q < (int64_t)R2 * A; q++) anext[q] = tanhf(o[q]);
    concat_rows(R2, D, next_obs, n, A, anext, xin);
    if (setup(LP, dP, R2, tws, ht, gt, &o) != 0) return -1;
    linear_net_forward(LP, dP, R2, PTP, xin, ht, o);
    for (int64_t q = 0; q < (int64_t)R2 * A; q++) {
        const float v = anext[q] + phi * tanhf(o[q]);
        anext[q] = v < -1.0f ? -1.0f : (v > 1.0f ? 1.0f : v);
    }
    concat_rows(R2, D, next_obs, n, A, anext, xin);
    if (setup(LQ, dq, R2, tws, hs, gs, &o) != 0) return -1;
    forward(LQ, dq, R2, 0, QTW, QTb, xin, hs, o);
    memcpy(soft, o, sizeof(float) * R2);
    forward(LQ, dq, R2, 1, QTW, QTb, xin, hs, o);
    for (int r = 0; r < R2; r++) {
        const float a0 = soft[r], a1 = o[r];
        const float mn = a1 < a0 ? a1 : a0, mx = a1 > a0 ? a1 : a0;
        soft[r] = lmbda * mn + (1.0f - lmbda) * mx;
    }
    for (int r = 0; r < B; r++) {
        float best = soft[(int64_t)r * n];
        for (int k = 1; k < n; k++) {
            const float v = soft[(int64_t)r * n + k];
            best = v > best ? v : best;
        }
        target[r] = rew[r] + discount * (1.0f - done[r]) * best;
    }

    /* the twin critics: sum over both of the MSE to the target */
    double q_loss = 0.0, q_sum = 0.0;
    for (int e = 0; e < 2; e++) {
        forward(LQ, dq, B, e, QW, Qb, in1, hq, oq);
        double l = 0.0;
        for (int r = 0; r < B; r++) {
            const float err = oq[r] - target[r];
            l += (double)err * err;
            q_sum += oq[r];
            gq[LQ][r] = 2.0f * err * inv_b;
        }
        q_loss += l / B;
        stacked_grads(LQ, dq, B, e, QW, GQW, GQb, hq, gq, 0.0f);
    }

    /* the perturbation network: -mean Q_1(s, clip(a + phi tanh(P(s, a)))), a = G(s, clip(n3)),
     * the decoder and the critics frozen */
    for (int r = 0; r < B; r++) {
        float *x = in2 + (int64_t)r * (D + Lz);
        memcpy(x, obs + (int64_t)r * D, sizeof(float) * D);
        for (int l = 0; l < Lz; l++) {
            const float z = n3[(int64_t)r * Lz + l];
            x[D + l] = z < -0.5f ? -0.5f : (z > 0.5f ? 0.5f : z);
        }
    }
    linear_net_forward(LG, dG, B, GP, in2, hg, og);
    for (int64_t q = 0; q < (int64_t)B * A; q++) ab[q] = tanhf(og[q]);
    concat_rows(B, D, obs, 1, A, ab, in2);
    linear_net_forward(LP, dP, B, PP, in2, hp_, op);
    float *th = anext;  /* tanh(P(s, a)), kept for the backward pass */
    for (int64_t q = 0; q < (int64_t)B * A; q++) {
        th[q] = tanhf(op[q]);
        const float v = ab[q] + phi * th[q];
        op[q] = v;  /* the sum before the clip: the clip's gradient mask */
        ab[q] = v < -1.0f ? -1.0f : (v > 1.0f ? 1.0f : v);
    }
    concat_rows(B, D, obs, 1, A, ab, in1);  /* in2 stays P's input, for its backward pass */
    forward(LQ, dq, B, 0, QW, Qb, in1, hq, oq);
    double a_loss = 0.0;
    for (int r = 0; r < B; r++) {
        a_loss -= oq[r];
        gq[LQ][r] = -inv_b;
    }
    stacked_input_grad(LQ, dq, B, 0, QW, hq, gq, gin);
    for (int r = 0; r < B; r++) {
        for (int c = 0; c < A; c++) {
            const int64_t q = (int64_t)r * A + c;
            const float v = op[q];
            const float g_v = (v >= -1.0f && v <= 1.0f) ? gin[(int64_t)r * (D + A) + D + c] : 0.0f;
            gp[LP][q] = g_v * phi * (1.0f - th[q] * th[q]);
        }
    }
    linear_backward(LP, dP, B, PP, GPP, hp_, gp);

    /* one Adam step over every parameter, then the targets */
    for (int k = 0; k < n_adam; k++)
        adam_update(AdN[k], AdP[k], AdG[k], AdM[k], AdV[k], hp[5], hp[6], hp[7], hp[8], hp[9]);
    polyak_twins(LQ, dq, QW, Qb, QTW, QTb, tau);
    for (int i = 0; i < LP; i++) {
        const int64_t nw = (int64_t)dP[i] * dP[i + 1], nb = dP[i + 1];
        float *tw = PTP[2 * i], *tb = PTP[2 * i + 1];
        const float *sw = PP[2 * i], *sb = PP[2 * i + 1];
        for (int64_t j = 0; j < nw; j++) tw[j] += tau * (sw[j] - tw[j]);
        for (int64_t j = 0; j < nb; j++) tb[j] += tau * (sb[j] - tb[j]);
    }
    metrics[0] = vae_loss;
    metrics[1] = q_loss;
    metrics[2] = a_loss / B;
    metrics[3] = q_sum / (2.0 * B);
    return 0;
}
