// The exact forward-Laplacian pass of a tanh MLP and its backward in θ, fused and
// blocked over the batch (codesign.hjb.fused builds and loads this file).
//
// Network: z0 = (ρ̃, x̃) ∈ R^{D0}; a_1 = W_1 z0 + b_1; h_i = tanh(a_i); a_{i+1} = W_{i+1} h_i + b_{i+1}
// for the m hidden layers, o = W_o h_m + b_o (nout outputs, W_o nout × H_m). With k shared directions d_j (in the
// normalised input, columns l.. of z0) and weights w_j it returns o, D_j = ∂_j o and
// Lap = Σ_j w_j ∂_j² o, the recursion of ValueNetwork.derivatives in codesign/hjb/network.py:
//   ∂_j h = s ⊙ ∂_j a,  Σ_j w_j ∂_j² h = s ⊙ (Σ_j w_j ∂_j² a − 2 h ⊙ Σ_j w_j (∂_j a)²),  s = 1 − h².
// The first layer's ∂_j a_1 = A_j is the same at every point, so layer 2's ∂_j a_2 = (s_1 ⊙ A_j) W_2ᵀ
// is one product s_1 M with M[p, (j, q)] = A_jp W_2,qp (while M fits a core's cache; beyond,
// s_1 ⊙ A_j is formed block by block). In the code the hidden layers count from 0: H[0] is the
// first one's width, W[0] its weights and W[m] the output row.
//
// Why a hand-written pass: the batch is cut into blocks of points whose (block, k, H)
// tensors stay in one core's cache, the threads of block_pool.h take the blocks one at a
// time (each block with single-threaded GEMMs and its own gradient accumulators, summed in
// block order), and the elementwise work of each
// layer is one loop instead of a chain of tensor operations. The forward saves h_i and, for
// i ≥ 2, the Laplacian pre-activations, ∂a_i and Σ_j w_j (∂_j a_i)²; the backward reads them
// block by block and needs no recomputation but s = 1 − h² and ∂h = s ⊙ ∂a.
//
// BLAS and the vector tanh come from the MKL inside libtorch_cpu (sgemm_/dgemm_, vsTanh/vdTanh).

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>
#include "block_pool.h"

extern "C" {
void sgemm_(const char*, const char*, const int*, const int*, const int*, const float*, const float*, const int*,
            const float*, const int*, const float*, float*, const int*);
void dgemm_(const char*, const char*, const int*, const int*, const int*, const double*, const double*,
            const int*, const double*, const int*, const double*, double*, const int*);
void vsTanh(int n, const float* a, float* r);
void vdTanh(int n, const double* a, double* r);
}

namespace {

// Row-major C (M×N) = alpha op(A) op(B) + beta C, through column-major BLAS on the transposes.
inline void gemm(bool tA, bool tB, int M, int N, int K, float alpha, const float* A, int lda, const float* B,
                 int ldb, float beta, float* C, int ldc) {
    const char ta = tB ? 'T' : 'N', tb = tA ? 'T' : 'N';
    sgemm_(&ta, &tb, &N, &M, &K, &alpha, B, &ldb, A, &lda, &beta, C, &ldc);
}
inline void gemm(bool tA, bool tB, int M, int N, int K, double alpha, const double* A, int lda, const double* B,
                 int ldb, double beta, double* C, int ldc) {
    const char ta = tB ? 'T' : 'N', tb = tA ? 'T' : 'N';
    dgemm_(&ta, &tb, &N, &M, &K, &alpha, B, &ldb, A, &lda, &beta, C, &ldc);
}
inline void vtanh(int n, const float* a, float* r) { vsTanh(n, a, r); }
inline void vtanh(int n, const double* a, double* r) { vdTanh(n, a, r); }

template <class T>
struct Net {
    int N, D0, l, k, m, nout;
    const int* H;     // m hidden widths
    const T* z0;      // N × D0
    const T* dx;      // k × (D0 − l)
    const T* w;       // k
    const T* const* W;  // m + 1 weights, W[i] is H[i] × H[i−1] (H[−1] = D0, H[m] = nout)
    const T* const* b;  // m + 1 biases
    T* const* Hs;     // m: N × H[i], tanh(a_i)
    T* const* LA;     // m: N × H[i], Σ_j w_j ∂_j² a_i (index 0 unused)
    T* const* DA;     // m: N × k × H[i], ∂_j a_i (index 0 unused)
    T* const* QS;     // m: N × H[i], Σ_j w_j (∂_j a_i)² (index 0 unused)
    T* A;             // k × H[0]
    T* M;             // H[0] × k × H[1]
    T* q;             // H[0]: Σ_j w_j A_j²
    bool factored;    // layer 2's ∂a through M (while M fits a core's cache), else through s_1 ⊙ A_j
    int Hmax() const { return *std::max_element(H, H + m); }
};

// M (H[0] × k × H[1]) is used while it is at most this large; beyond, every block would
// stream it from memory for a few rows, and ∂h_1 = s_1 ⊙ A_j is formed per block instead.
constexpr size_t FACTOR_LIMIT = 256u << 10;

template <class T>
struct Work {  // per-thread scratch, kept between calls
    std::vector<T> s, L, a, Dh, gh, gL, gDh, gDa, ga, gLa, gs, gQ, sp, Lp, Dhp;
    void fit(size_t rows, size_t big) {
        for (auto* v : {&s, &L, &a, &gh, &gL, &ga, &gLa, &gs, &gQ, &sp, &Lp})
            if (v->size() < rows) v->resize(rows);
        for (auto* v : {&Dh, &gDh, &gDa, &Dhp})
            if (v->size() < big) v->resize(big);
    }
};

template <class T>
Work<T>& work() {
    static thread_local Work<T> wk;
    return wk;
}

// out[r, j, :] = s[r, :] ⊙ D[r, j, :] (∂h = s ⊙ ∂a), or with shared directions D[j, :] (∂h_1 = s_1 ⊙ A_j).
template <class T>
void scale_directions(int nc, int k, int H, const T* __restrict s, const T* __restrict D, bool shared,
                      T* __restrict out) {
    for (int r = 0; r < nc; ++r)
        for (int j = 0; j < k; ++j) {
            const T* __restrict Dr = D + (shared ? (size_t)j : (size_t)r * k + j) * H;
            const T* __restrict sr = s + (size_t)r * H;
            T* __restrict Hr = out + ((size_t)r * k + j) * H;
#pragma omp simd
            for (int p = 0; p < H; ++p) Hr[p] = sr[p] * Dr[p];
        }
}

template <class T>
void shared_setup(const Net<T>& n) {
    const int H0 = n.H[0], H1 = n.H[1], d = n.D0 - n.l, k = n.k;
    gemm(false, true, k, H0, d, T(1), n.dx, d, n.W[0] + n.l, n.D0, T(0), n.A, H0);
    for (int p = 0; p < H0; ++p) {
        T acc = 0;
        for (int j = 0; j < k; ++j) acc += n.w[j] * n.A[j * H0 + p] * n.A[j * H0 + p];
        n.q[p] = acc;
    }
    if (!n.factored) return;
    const T* W1 = n.W[1];  // H1 × H0
    for (int p = 0; p < H0; ++p)
        for (int j = 0; j < k; ++j) {
            const T Ajp = n.A[j * H0 + p];
            T* row = n.M + ((size_t)p * k + j) * H1;
            for (int qq = 0; qq < H1; ++qq) row[qq] = Ajp * W1[(size_t)qq * H0 + p];
        }
}


// s = 1 − h² and L = s ⊙ (La − 2 h ⊙ Q) of hidden layer i ≥ 1 on a block, from the saved h, La, Q.
template <class T>
void layer_state(const Net<T>& n, int i, int n0, int nc, T* __restrict s, T* __restrict L) {
    const int Hi = n.H[i];
    const T* __restrict h = n.Hs[i] + (size_t)n0 * Hi;
    const T* __restrict La = n.LA[i] + (size_t)n0 * Hi;
    const T* __restrict Q = n.QS[i] + (size_t)n0 * Hi;
#pragma omp simd
    for (size_t e = 0; e < (size_t)nc * Hi; ++e) {
        const T sv = 1 - h[e] * h[e];
        s[e] = sv;
        L[e] = sv * (La[e] - 2 * h[e] * Q[e]);
    }
}

// Forward over the points [n0, n0 + nc).
template <class T>
void forward_block(const Net<T>& n, int n0, int nc, T* o, T* Do, T* Lo) {
    const int k = n.k, m = n.m;
    Work<T>& wk = work<T>();
    wk.fit((size_t)nc * n.Hmax(), (size_t)nc * k * n.Hmax());
    T *s = wk.s.data(), *L = wk.L.data(), *a = wk.a.data(), *Dh = wk.Dh.data();
    // layer 1
    const int H0 = n.H[0];
    T* h = n.Hs[0] + (size_t)n0 * H0;
    gemm(false, true, nc, H0, n.D0, T(1), n.z0 + (size_t)n0 * n.D0, n.D0, n.W[0], n.D0, T(0), h, H0);
    for (int r = 0; r < nc; ++r)
        for (int p = 0; p < H0; ++p) h[r * H0 + p] += n.b[0][p];
    vtanh(nc * H0, h, h);
    for (int r = 0; r < nc; ++r)
        for (int p = 0; p < H0; ++p) {
            const T hv = h[r * H0 + p], sv = 1 - hv * hv;
            s[r * H0 + p] = sv;
            L[r * H0 + p] = -2 * sv * hv * n.q[p];
        }
    // layer 2's pre-activations from the factored first layer
    const int H1 = n.H[1];
    if (n.factored) {
        gemm(false, false, nc, k * H1, H0, T(1), s, H0, n.M, k * H1, T(0), n.DA[1] + (size_t)n0 * k * H1, k * H1);
    } else {
        scale_directions(nc, k, H0, s, n.A, true, Dh);
        gemm(false, true, nc * k, H1, H0, T(1), Dh, H0, n.W[1], H0, T(0), n.DA[1] + (size_t)n0 * k * H1, H1);
    }
    gemm(false, true, nc, H1, H0, T(1), h, H0, n.W[1], H0, T(0), a, H1);
    gemm(false, true, nc, H1, H0, T(1), L, H0, n.W[1], H0, T(0), n.LA[1] + (size_t)n0 * H1, H1);
    for (int i = 1; i < m; ++i) {
        const int Hi = n.H[i];
        T* hi = n.Hs[i] + (size_t)n0 * Hi;
        const T* La = n.LA[i] + (size_t)n0 * Hi;
        const T* Da = n.DA[i] + (size_t)n0 * k * Hi;
        T* Q = n.QS[i] + (size_t)n0 * Hi;
        for (int r = 0; r < nc; ++r)
            for (int p = 0; p < Hi; ++p) hi[r * Hi + p] = a[r * Hi + p] + n.b[i][p];
        vtanh(nc * Hi, hi, hi);
        for (int r = 0; r < nc; ++r) {
            T* Qr = Q + (size_t)r * Hi;
            for (int p = 0; p < Hi; ++p) Qr[p] = 0;
            for (int j = 0; j < k; ++j) {
                const T* Dr = Da + ((size_t)r * k + j) * Hi;
                const T wj = n.w[j];
#pragma omp simd
                for (int p = 0; p < Hi; ++p) Qr[p] += wj * Dr[p] * Dr[p];
            }
        }
        layer_state(n, i, n0, nc, s, L);
        if (i + 1 < m) {
            const int Hn = n.H[i + 1];
            scale_directions(nc, k, Hi, s, Da, false, Dh);
            gemm(false, true, nc * k, Hn, Hi, T(1), Dh, Hi, n.W[i + 1], Hi, T(0), n.DA[i + 1] + (size_t)n0 * k * Hn,
                 Hn);
            gemm(false, true, nc, Hn, Hi, T(1), hi, Hi, n.W[i + 1], Hi, T(0), a, Hn);
            gemm(false, true, nc, Hn, Hi, T(1), L, Hi, n.W[i + 1], Hi, T(0), n.LA[i + 1] + (size_t)n0 * Hn, Hn);
        } else {  // output layer: o (N × nout), Do (N × k × nout), Lo (N × nout)
            const int Q = n.nout;
            for (int r = 0; r < nc; ++r)
                for (int qo = 0; qo < Q; ++qo) {
                    const T* wo = n.W[m] + (size_t)qo * Hi;
                    T ov = n.b[m][qo], lv = 0;
                    for (int p = 0; p < Hi; ++p) {
                        ov += wo[p] * hi[r * Hi + p];
                        lv += wo[p] * L[r * Hi + p];
                    }
                    o[(size_t)(n0 + r) * Q + qo] = ov;
                    Lo[(size_t)(n0 + r) * Q + qo] = lv;
                    for (int j = 0; j < k; ++j) {
                        const T* Dr = Da + ((size_t)r * k + j) * Hi;
                        const T* sr = s + (size_t)r * Hi;
                        T dv = 0;
#pragma omp simd reduction(+ : dv)
                        for (int p = 0; p < Hi; ++p) dv += wo[p] * sr[p] * Dr[p];
                        Do[((size_t)(n0 + r) * k + j) * Q + qo] = dv;
                    }
                }
        }
    }
}

template <class T>
struct Span {  // a view of one accumulator array
    T* p;
    T* data() const { return p; }
    T& operator[](size_t i) const { return p[i]; }
};

template <class T>
struct Grads {  // one block's accumulators
    std::vector<Span<T>> gW, gb;
    Span<T> G, gq;  // G = Σ s_1ᵀ ∂a_2-gradient (H0 × k·H1), gq (H0)
};

// Backward over the points [n0, n0 + nc), adding into g. For hidden layer i, from the
// gradients gh, gL, gDh of h_i, L_i = s ⊙ (La − 2 h ⊙ Q) and ∂h_i = s ⊙ ∂a_i:
//   gLa = gL s,  gQ = −2 gL s h,  g∂a_j = gDh_j s + 2 w_j ∂a_j gQ,
//   gs = gL (La − 2 h Q) + Σ_j gDh_j ∂a_j,  ga = (gh − 2 gL s Q − 2 h gs) s,
// and through a_i = W h_{i−1} + b, La_i = W L_{i−1}, ∂a_i = W ∂h_{i−1} to W, b and layer i − 1.
template <class T>
void backward_block(const Net<T>& n, int n0, int nc, const T* go, const T* gDo, const T* gLo, Grads<T>& g) {
    const int k = n.k, m = n.m;
    Work<T>& wk = work<T>();
    wk.fit((size_t)nc * n.Hmax(), (size_t)nc * k * n.Hmax());
    T *s = wk.s.data(), *L = wk.L.data(), *sp = wk.sp.data(), *Lp = wk.Lp.data();
    T *gh = wk.gh.data(), *gL = wk.gL.data(), *gDh = wk.gDh.data(), *gDa = wk.gDa.data(), *Dhp = wk.Dhp.data();
    T *__restrict ga = wk.ga.data(), *__restrict gLa = wk.gLa.data(), *__restrict gs = wk.gs.data();
    T* __restrict gQ = wk.gQ.data();
    // output layer
    {
        const int Hm = n.H[m - 1];
        layer_state(n, m - 1, n0, nc, s, L);
        const T* __restrict h = n.Hs[m - 1] + (size_t)n0 * Hm;
        const T* __restrict Da = n.DA[m - 1] + (size_t)n0 * k * Hm;
        const int Q = n.nout;
        std::fill(gh, gh + (size_t)nc * Hm, T(0));
        std::fill(gL, gL + (size_t)nc * Hm, T(0));
        std::fill(gDh, gDh + (size_t)nc * k * Hm, T(0));
        for (int qo = 0; qo < Q; ++qo) {
            const T* __restrict wo = n.W[m] + (size_t)qo * Hm;
            T* __restrict gWo = g.gW[m].data() + (size_t)qo * Hm;
            T gbo = 0;
            for (int r = 0; r < nc; ++r) {
                const T gor = go[(size_t)(n0 + r) * Q + qo], glr = gLo[(size_t)(n0 + r) * Q + qo];
                const T* __restrict sr = s + (size_t)r * Hm;
                const T* __restrict Lr = L + (size_t)r * Hm;
                const T* __restrict hr = h + (size_t)r * Hm;
                T* __restrict ghr = gh + (size_t)r * Hm;
                T* __restrict gLr = gL + (size_t)r * Hm;
                gbo += gor;
#pragma omp simd
                for (int p = 0; p < Hm; ++p) {
                    gWo[p] += gor * hr[p] + glr * Lr[p];
                    ghr[p] += gor * wo[p];
                    gLr[p] += glr * wo[p];
                }
                for (int j = 0; j < k; ++j) {
                    const T gd = gDo[((size_t)(n0 + r) * k + j) * Q + qo];
                    const T* __restrict Dr = Da + ((size_t)r * k + j) * Hm;
                    T* __restrict gr = gDh + ((size_t)r * k + j) * Hm;
#pragma omp simd
                    for (int p = 0; p < Hm; ++p) {
                        gWo[p] += gd * sr[p] * Dr[p];
                        gr[p] += gd * wo[p];
                    }
                }
            }
            g.gb[m][qo] += gbo;
        }
    }
    for (int i = m - 1; i >= 1; --i) {
        const int Hi = n.H[i], Hp = n.H[i - 1];
        const T* __restrict h = n.Hs[i] + (size_t)n0 * Hi;
        const T* __restrict La = n.LA[i] + (size_t)n0 * Hi;
        const T* __restrict Q = n.QS[i] + (size_t)n0 * Hi;
        const T* __restrict Da = n.DA[i] + (size_t)n0 * k * Hi;
        T* __restrict gbi = g.gb[i].data();
        const T* __restrict ss = s;
        const T* __restrict ghh = gh;
        const T* __restrict gLL = gL;
#pragma omp simd
        for (size_t e = 0; e < (size_t)nc * Hi; ++e) {
            gLa[e] = gLL[e] * ss[e];
            gQ[e] = -2 * gLL[e] * ss[e] * h[e];
            gs[e] = gLL[e] * (La[e] - 2 * h[e] * Q[e]);
        }
        for (int r = 0; r < nc; ++r) {
            T* __restrict gsr = gs + (size_t)r * Hi;
            const T* __restrict gQr = gQ + (size_t)r * Hi;
            const T* __restrict sr = ss + (size_t)r * Hi;
            for (int j = 0; j < k; ++j) {
                const T* __restrict Dr = Da + ((size_t)r * k + j) * Hi;
                const T* __restrict gr = gDh + ((size_t)r * k + j) * Hi;
                T* __restrict gar = gDa + ((size_t)r * k + j) * Hi;
                const T w2 = 2 * n.w[j];
#pragma omp simd
                for (int p = 0; p < Hi; ++p) {
                    gsr[p] += gr[p] * Dr[p];
                    gar[p] = gr[p] * sr[p] + w2 * Dr[p] * gQr[p];
                }
            }
        }
#pragma omp simd
        for (size_t e = 0; e < (size_t)nc * Hi; ++e)
            ga[e] = (ghh[e] - 2 * gLL[e] * ss[e] * Q[e] - 2 * h[e] * gs[e]) * ss[e];
        for (int r = 0; r < nc; ++r)
#pragma omp simd
            for (int p = 0; p < Hi; ++p) gbi[p] += ga[(size_t)r * Hi + p];
        T* gWi = g.gW[i].data();  // Hi × Hp
        const T* hp = n.Hs[i - 1] + (size_t)n0 * Hp;
        if (i >= 2) {
            layer_state(n, i - 1, n0, nc, sp, Lp);
            const T* __restrict Dap = n.DA[i - 1] + (size_t)n0 * k * Hp;
            scale_directions(nc, k, Hp, sp, Dap, false, Dhp);
            gemm(true, false, Hi, Hp, nc, T(1), ga, Hi, hp, Hp, T(1), gWi, Hp);
            gemm(true, false, Hi, Hp, nc, T(1), gLa, Hi, Lp, Hp, T(1), gWi, Hp);
            gemm(true, false, Hi, Hp, nc * k, T(1), gDa, Hi, Dhp, Hp, T(1), gWi, Hp);
            gemm(false, false, nc, Hp, Hi, T(1), ga, Hi, n.W[i], Hp, T(0), gh, Hp);
            gemm(false, false, nc, Hp, Hi, T(1), gLa, Hi, n.W[i], Hp, T(0), gL, Hp);
            gemm(false, false, nc * k, Hp, Hi, T(1), gDa, Hi, n.W[i], Hp, T(0), gDh, Hp);
            std::swap(s, sp);
            std::swap(L, Lp);
        } else {  // i == 1: the first layer's directional part is factored through M
            const int H0 = Hp;
            const T* __restrict q = n.q;
            for (int r = 0; r < nc; ++r)
#pragma omp simd
                for (int p = 0; p < H0; ++p) {
                    const T hv = hp[r * H0 + p], sv = 1 - hv * hv;
                    sp[r * H0 + p] = sv;
                    Lp[r * H0 + p] = -2 * sv * hv * q[p];
                }
            gemm(true, false, Hi, H0, nc, T(1), ga, Hi, hp, H0, T(1), gWi, H0);
            gemm(true, false, Hi, H0, nc, T(1), gLa, Hi, Lp, H0, T(1), gWi, H0);
            gemm(false, false, nc, H0, Hi, T(1), ga, Hi, n.W[1], H0, T(0), gh, H0);
            gemm(false, false, nc, H0, Hi, T(1), gLa, Hi, n.W[1], H0, T(0), gL, H0);
            if (n.factored) {  // G += s_1ᵀ g∂a_2 (contracted with A and W_2 after the blocks), gs from ∂h_1 = s_1 ⊙ A
                gemm(true, false, H0, k * Hi, nc, T(1), sp, H0, gDa, k * Hi, T(1), g.G.data(), k * Hi);
                gemm(false, true, nc, H0, k * Hi, T(1), gDa, k * Hi, n.M, k * Hi, T(0), gs, H0);
            } else {  // ∂h_1 = s_1 ⊙ A_j formed: W_2 += g∂a_2ᵀ ∂h_1, g∂h_1 = g∂a_2 W_2, gs = Σ_j g∂h_1 A_j, G = gA += Σ g∂h_1 s_1
                scale_directions(nc, k, H0, sp, n.A, true, Dhp);
                gemm(true, false, Hi, H0, nc * k, T(1), gDa, Hi, Dhp, H0, T(1), gWi, H0);
                gemm(false, false, nc * k, H0, Hi, T(1), gDa, Hi, n.W[1], H0, T(0), gDh, H0);
                T* __restrict gA = g.G.data();
                for (int r = 0; r < nc; ++r) {
                    T* __restrict gsr = gs + (size_t)r * H0;
                    const T* __restrict sr = sp + (size_t)r * H0;
                    for (int p = 0; p < H0; ++p) gsr[p] = 0;
                    for (int j = 0; j < k; ++j) {
                        const T* __restrict Aj = n.A + (size_t)j * H0;
                        const T* __restrict gr = gDh + ((size_t)r * k + j) * H0;
                        T* __restrict gAj = gA + (size_t)j * H0;
#pragma omp simd
                        for (int p = 0; p < H0; ++p) {
                            gsr[p] += gr[p] * Aj[p];
                            gAj[p] += gr[p] * sr[p];
                        }
                    }
                }
            }
            // layer 1
            T* __restrict gq = g.gq.data();
            T* __restrict gb0 = g.gb[0].data();
            const T* __restrict ghh1 = gh;
            const T* __restrict gL1 = gL;
            const T* __restrict s1 = sp;
            for (int r = 0; r < nc; ++r)
#pragma omp simd
                for (int p = 0; p < H0; ++p) {
                    const size_t e = (size_t)r * H0 + p;
                    const T hv = hp[e], sv = s1[e], gl = gL1[e];
                    const T gsv = gs[e] - 2 * gl * hv * q[p];
                    gq[p] += -2 * gl * sv * hv;
                    const T gav = (ghh1[e] - 2 * gl * sv * q[p] - 2 * hv * gsv) * sv;
                    ga[e] = gav;
                    gb0[p] += gav;
                }
            gemm(true, false, H0, n.D0, nc, T(1), ga, H0, n.z0 + (size_t)n0 * n.D0, n.D0, T(1), g.gW[0].data(), n.D0);
        }
    }
}

// Blocks per call where the cache rule gives fewer: enough for the pool to balance them
// when a thread is held up. The block size depends on the shapes only, never on the
// thread count, so the numbers are the same with any number of threads.
constexpr int MIN_BLOCKS = 8;

template <class T>
int block_size(const Net<T>& n) {
    // about 256 KiB per (block, k, H) array: a handful of them fit one core's L2
    const int b = (int)std::max<size_t>(8, (256u << 10) / ((size_t)n.k * n.Hmax() * sizeof(T)));
    return std::max(1, std::min(b, (n.N + MIN_BLOCKS - 1) / MIN_BLOCKS));
}

template <class T>
void forward(const Net<T>& n, T* o, T* Do, T* Lo, int nthreads, int block) {
    shared_setup(n);
    if (block <= 0) block = block_size(n);
    const int nb = (n.N + block - 1) / block;
    codesign::pool().run(nb, nthreads, [&](int c) {
        forward_block(n, c * block, std::min(block, n.N - c * block), o, Do, Lo);
    });
}

// One block's gradient accumulators: views into that block's slice of a flat buffer.
template <class T>
struct Layout {
    std::vector<size_t> at, len;  // gW[0..m], gb[0..m], G, gq
    size_t total = 0;
    Layout(const Net<T>& n) {
        const int m = n.m, H0 = n.H[0];
        auto add = [&](size_t count) { at.push_back(total); len.push_back(count); total += count; };
        for (int i = 0; i <= m; ++i) add((size_t)(i == m ? n.nout : n.H[i]) * (i == 0 ? n.D0 : n.H[i - 1]));
        for (int i = 0; i <= m; ++i) add(i == m ? n.nout : n.H[i]);
        add(n.factored ? (size_t)H0 * n.k * n.H[1] : (size_t)n.k * H0);
        add(H0);
    }
    Grads<T> view(T* base, int m) const {
        Grads<T> g;
        for (int i = 0; i <= m; ++i) {
            g.gW.push_back({base + at[i]});
            g.gb.push_back({base + at[m + 1 + i]});
        }
        g.G = {base + at[2 * m + 2]};
        g.gq = {base + at[2 * m + 3]};
        return g;
    }
};

template <class T>
void backward(const Net<T>& n, const T* go, const T* gDo, const T* gLo, T* const* gW, T* const* gb, int nthreads,
              int block) {
    const int m = n.m, H0 = n.H[0], H1 = n.H[1], k = n.k, d = n.D0 - n.l;
    if (block <= 0) block = block_size(n);
    const int nb = (n.N + block - 1) / block;
    const Layout<T> lay(n);
    // each block adds into its own slice, kept between calls of this thread (no page faults per call)
    static thread_local std::vector<T> slices;
    if (slices.size() < (size_t)nb * lay.total) slices.resize((size_t)nb * lay.total);
    T* base = slices.data();
    codesign::pool().run(nb, nthreads, [&](int c) {
        T* mine = base + (size_t)c * lay.total;
        std::fill(mine, mine + lay.total, T(0));
        Grads<T> g = lay.view(mine, m);
        backward_block(n, c * block, std::min(block, n.N - c * block), go, gDo, gLo, g);
    });
    // the sum over blocks, in block order (the same numbers with any thread count), in pieces
    std::vector<T> G(lay.len[2 * m + 2]), gq(H0);
    struct Piece { T* dst; size_t from, count; };
    std::vector<Piece> pieces;
    constexpr size_t PIECE = 8192;
    for (size_t a = 0; a < lay.at.size(); ++a) {
        T* dst = a <= (size_t)m ? gW[a] : a <= (size_t)(2 * m + 1) ? gb[a - m - 1] : a == (size_t)(2 * m + 2) ? G.data() : gq.data();
        for (size_t e = 0; e < lay.len[a]; e += PIECE)
            pieces.push_back({dst + e, lay.at[a] + e, std::min(PIECE, lay.len[a] - e)});
    }
    codesign::pool().run((int)pieces.size(), nthreads, [&](int r) {
        const Piece& pc = pieces[r];
        std::copy(base + pc.from, base + pc.from + pc.count, pc.dst);
        for (int c = 1; c < nb; ++c) {
            const T* src = base + (size_t)c * lay.total + pc.from;
#pragma omp simd
            for (size_t e = 0; e < pc.count; ++e) pc.dst[e] += src[e];
        }
    });
    // through M[p, j, q] = A_jp W_2,qp and q_p = Σ_j w_j A_jp², then A = dx W_1[:, l:]ᵀ
    std::vector<T> gA((size_t)k * H0, T(0));
    const T* W1 = n.W[1];
    T* gW1 = gW[1];
    for (int p = 0; p < H0; ++p)
        for (int j = 0; j < k; ++j) {
            const T Ajp = n.A[j * H0 + p];
            T acc_a = 0;
            if (n.factored) {  // G[p, j, q] = Σ_n s_1,np g∂a_2,njq: into W_2 and A through M
                const T* Gr = G.data() + ((size_t)p * k + j) * H1;
                for (int qq = 0; qq < H1; ++qq) {
                    gW1[(size_t)qq * H0 + p] += Gr[qq] * Ajp;
                    acc_a += Gr[qq] * W1[(size_t)qq * H0 + p];
                }
            } else {  // G is gA already (W_2's share was added block by block)
                acc_a = G[j * H0 + p];
            }
            gA[j * H0 + p] = acc_a + 2 * n.w[j] * Ajp * gq[p];
        }
    gemm(true, false, H0, d, k, T(1), gA.data(), H0, n.dx, d, T(1), gW[0] + n.l, n.D0);
}

template <class T>
Net<T> make_net(int N, int D0, int l, int k, int m, int nout, const int* H, const T* z0, const T* dx, const T* w,
                const T* const* W, const T* const* b, T* const* Hs, T* const* LA, T* const* DA, T* const* QS, T* A,
                T* M, T* q) {
    const bool factored = (size_t)H[0] * k * H[1] * sizeof(T) <= FACTOR_LIMIT;
    return Net<T>{N, D0, l, k, m, nout, H, z0, dx, w, W, b, Hs, LA, DA, QS, A, M, q, factored};
}

}  // namespace

#define CODESIGN_ENTRY(T, suffix)                                                                                 \
    extern "C" int codesign_fl_forward_##suffix(int N, int D0, int l, int k, int m, int nout, const int* H, const T* z0, \
                                                 const T* dx, const T* w, const T* const* W, const T* const* b,  \
                                                 T* const* Hs, T* const* LA, T* const* DA, T* const* QS, T* A, T* M, T* q, T* o, \
                                                 T* Do, T* Lo, int nthreads, int block) {                         \
        if (m < 2 || N < 1 || k < 1 || nout < 1) return 1;                                                        \
        forward(make_net<T>(N, D0, l, k, m, nout, H, z0, dx, w, W, b, Hs, LA, DA, QS, A, M, q), o, Do, Lo, nthreads, block); \
        return 0;                                                                                                 \
    }                                                                                                             \
    extern "C" int codesign_fl_backward_##suffix(int N, int D0, int l, int k, int m, int nout, const int* H, const T* z0, \
                                                  const T* dx, const T* w, const T* const* W, const T* const* b, \
                                                  T* const* Hs, T* const* LA, T* const* DA, T* const* QS, T* A, T* M, T* q,    \
                                                  const T* go, const T* gDo, const T* gLo, T* const* gW,         \
                                                  T* const* gb, int nthreads, int block) {                       \
        if (m < 2 || N < 1 || k < 1 || nout < 1) return 1;                                                        \
        backward(make_net<T>(N, D0, l, k, m, nout, H, z0, dx, w, W, b, Hs, LA, DA, QS, A, M, q), go, gDo, gLo, gW, gb, \
                 nthreads, block);                                                                                \
        return 0;                                                                                                 \
    }

CODESIGN_ENTRY(float, f32)
CODESIGN_ENTRY(double, f64)
