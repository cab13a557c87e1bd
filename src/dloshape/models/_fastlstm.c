/* The whole forward pass of the time-series bi-LSTM for small batches, in one call.
 *
 * Compiled on first use by dloshape.models.native (gcc/cc -O3 -march=native -ffast-math) and loaded
 * with ctypes. Plain C loops written so the compiler vectorises them: every inner loop runs over a
 * contiguous row of weights, four weight rows at a time, so the accumulators are read and written
 * a quarter as often. Weights come packed in one float32 buffer (see native.py for the layout):
 * per layer  w_ih (K_l, 8H) | bias (8H) | w_hh forward (H, 4H) | w_hh backward (H, 4H),
 * then       w_head (M * 2H, O) | b_head (O); every matrix panelled (below), a bias plain.
 * Gate order is PyTorch's (i, f, g, o); the forward direction's gates come first in w_ih.
 * Normalisation is folded into the first projection and the head by the caller.
 */
#include <string.h>

/* tanh as a rational function on [-7.9, 7.9] (the float32 kernel Eigen uses), error ~1e-7. */
static inline float tanh_r(float v) {
    const float lim = 7.90531110763549805f;
    v = v < -lim ? -lim : (v > lim ? lim : v);
    float v2 = v * v;
    float p = v2 * -2.76076847742355e-16f + 2.00018790482477e-13f;
    p = p * v2 + -8.60467152213735e-11f;
    p = p * v2 + 5.12229709037114e-08f;
    p = p * v2 + 1.48572235717979e-05f;
    p = p * v2 + 6.37261928875436e-04f;
    p = p * v2 + 4.89352455891786e-03f;
    float q = v2 * 1.19825839466702e-06f + 1.18534705686654e-04f;
    q = q * v2 + 2.26843463243900e-03f;
    q = q * v2 + 4.89352518554385e-03f;
    return v * p / q;
}

/* Weight matrices (K, N) are stored in panels of 16 columns: panel p holds columns 16p..16p+15 of
 * every row k, contiguously ([N/16][K][16], N padded to a multiple of 16 with zeros), so each panel
 * is one sequential stream and one 16-float vector per row. GCC/Clang vector extensions compile to
 * AVX-512, AVX2 or SSE as the CPU has. */
#define PW 16
typedef float v16 __attribute__((vector_size(PW * sizeof(float))));
typedef float v16u __attribute__((vector_size(PW * sizeof(float)), aligned(4), may_alias));

static inline int panels(int n) { return (n + PW - 1) / PW; }

static inline v16 load16(const float *p) { return *(const v16u *)p; }

/* Adds the finished panel sums to the (possibly partial) last columns of an output row. */
static inline void add_panel(float *restrict out, int N, int p, v16 s) {
    const int cols = N - p * PW < PW ? N - p * PW : PW;
    for (int j = 0; j < cols; j++) out[p * PW + j] += s[j];
}

/* acc (N) += x (K) @ w (K, N; panelled). Two panels at a time with four partial sums each: eight
 * independent multiply-add chains, enough to hide the FMA latency. */
static void gemv_acc(int K, int N, const float *restrict x, const float *restrict w, float *restrict acc) {
    const int np = panels(N);
    int p = 0;
    for (; p + 2 <= np; p += 2) {
        const float *restrict wa = w + (long)p * K * PW, *restrict wb = wa + (long)K * PW;
        v16 a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0}, b0 = {0}, b1 = {0}, b2 = {0}, b3 = {0};
        int k = 0;
        for (; k + 4 <= K; k += 4) {
            const float x0 = x[k], x1 = x[k + 1], x2 = x[k + 2], x3 = x[k + 3];
            a0 += x0 * load16(wa + (long)k * PW);
            b0 += x0 * load16(wb + (long)k * PW);
            a1 += x1 * load16(wa + (long)(k + 1) * PW);
            b1 += x1 * load16(wb + (long)(k + 1) * PW);
            a2 += x2 * load16(wa + (long)(k + 2) * PW);
            b2 += x2 * load16(wb + (long)(k + 2) * PW);
            a3 += x3 * load16(wa + (long)(k + 3) * PW);
            b3 += x3 * load16(wb + (long)(k + 3) * PW);
        }
        for (; k < K; k++) {
            a0 += x[k] * load16(wa + (long)k * PW);
            b0 += x[k] * load16(wb + (long)k * PW);
        }
        add_panel(acc, N, p, (a0 + a1) + (a2 + a3));
        add_panel(acc, N, p + 1, (b0 + b1) + (b2 + b3));
    }
    if (p < np) {
        const float *restrict wa = w + (long)p * K * PW;
        v16 a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0};
        int k = 0;
        for (; k + 4 <= K; k += 4) {
            a0 += x[k] * load16(wa + (long)k * PW);
            a1 += x[k + 1] * load16(wa + (long)(k + 1) * PW);
            a2 += x[k + 2] * load16(wa + (long)(k + 2) * PW);
            a3 += x[k + 3] * load16(wa + (long)(k + 3) * PW);
        }
        for (; k < K; k++) a0 += x[k] * load16(wa + (long)k * PW);
        add_panel(acc, N, p, (a0 + a1) + (a2 + a3));
    }
}

/* pre (R, N) += x (R, K; row stride ldx) @ w (K, N; panelled) for R <= 8 rows: two panels at a time
 * are read once for all rows, with one accumulator vector per row and panel in registers. */
#define PROJ_ROWS(R)                                                                                  \
    static void proj_rows_##R(int K, int N, const float *restrict x, long ldx, const float *restrict w, \
                              float *restrict pre) {                                                  \
        const int np = panels(N);                                                                     \
        int p = 0;                                                                                    \
        for (; p + 2 <= np; p += 2) {                                                                 \
            const float *restrict wa = w + (long)p * K * PW, *restrict wb = wa + (long)K * PW;        \
            v16 a[R], b[R];                                                                           \
            for (int r = 0; r < R; r++) a[r] = b[r] = (v16){0};                                       \
            for (int k = 0; k < K; k++) {                                                             \
                const v16 va = load16(wa + (long)k * PW), vb = load16(wb + (long)k * PW);             \
                for (int r = 0; r < R; r++) {                                                         \
                    const float xr = x[r * ldx + k];                                                  \
                    a[r] += xr * va;                                                                  \
                    b[r] += xr * vb;                                                                  \
                }                                                                                     \
            }                                                                                         \
            for (int r = 0; r < R; r++) {                                                             \
                add_panel(pre + (long)r * N, N, p, a[r]);                                             \
                add_panel(pre + (long)r * N, N, p + 1, b[r]);                                         \
            }                                                                                         \
        }                                                                                             \
        if (p < np) {                                                                                 \
            const float *restrict wa = w + (long)p * K * PW;                                          \
            v16 a[R];                                                                                 \
            for (int r = 0; r < R; r++) a[r] = (v16){0};                                              \
            for (int k = 0; k < K; k++) {                                                             \
                const v16 va = load16(wa + (long)k * PW);                                             \
                for (int r = 0; r < R; r++) a[r] += x[r * ldx + k] * va;                              \
            }                                                                                         \
            for (int r = 0; r < R; r++) add_panel(pre + (long)r * N, N, p, a[r]);                     \
        }                                                                                             \
    }
PROJ_ROWS(1)
PROJ_ROWS(2)
PROJ_ROWS(3)
PROJ_ROWS(4)
PROJ_ROWS(5)
PROJ_ROWS(6)
PROJ_ROWS(7)
PROJ_ROWS(8)

static void proj_acc(int M, int K, int N, const float *restrict x, long ldx, const float *restrict w,
                     float *restrict pre) {
    for (int t = 0; t < M; t += 8) {
        const int r = M - t < 8 ? M - t : 8;
        const float *xt = x + (long)t * ldx;
        float *pt = pre + (long)t * N;
        switch (r) {
            case 1: proj_rows_1(K, N, xt, ldx, w, pt); break;
            case 2: proj_rows_2(K, N, xt, ldx, w, pt); break;
            case 3: proj_rows_3(K, N, xt, ldx, w, pt); break;
            case 4: proj_rows_4(K, N, xt, ldx, w, pt); break;
            case 5: proj_rows_5(K, N, xt, ldx, w, pt); break;
            case 6: proj_rows_6(K, N, xt, ldx, w, pt); break;
            case 7: proj_rows_7(K, N, xt, ldx, w, pt); break;
            default: proj_rows_8(K, N, xt, ldx, w, pt); break;
        }
    }
}

/* Floats one panelled (K, N) matrix takes. */
static inline long panelled(int K, int N) { return (long)panels(N) * K * PW; }

/* Both directions of one layer. pre (M, 8H): input projections plus biases; y (M, 2H) out.
 * scratch: 4H + 2H floats. */
static void recurrence(int M, int H, const float *restrict pre, const float *restrict whf,
                       const float *restrict whb, float *restrict y, float *restrict scratch) {
    float *restrict z = scratch;          /* 4H gate pre-activations */
    float *restrict h = scratch + 4 * H;  /* H */
    float *restrict c = h + H;            /* H */
    for (int dir = 0; dir < 2; dir++) {
        const float *restrict whh = dir ? whb : whf;
        const int off = 4 * H * dir, col = H * dir;
        for (int s = 0; s < M; s++) {
            const int t = dir ? M - 1 - s : s;
            memcpy(z, pre + (long)t * 8 * H + off, sizeof(float) * 4 * H);
            if (s > 0) gemv_acc(H, 4 * H, h, whh, z);
            /* sigmoid(x) = (tanh(x / 2) + 1) / 2; g uses tanh */
            for (int j = 0; j < 2 * H; j++) z[j] = 0.5f * tanh_r(0.5f * z[j]) + 0.5f;
            for (int j = 2 * H; j < 3 * H; j++) z[j] = tanh_r(z[j]);
            for (int j = 3 * H; j < 4 * H; j++) z[j] = 0.5f * tanh_r(0.5f * z[j]) + 0.5f;
            float *restrict yt = y + (long)t * 2 * H + col;
            if (s == 0) {
                for (int j = 0; j < H; j++) c[j] = z[j] * z[2 * H + j];
            } else {
                for (int j = 0; j < H; j++) c[j] = z[H + j] * c[j] + z[j] * z[2 * H + j];
            }
            for (int j = 0; j < H; j++) {
                h[j] = z[3 * H + j] * tanh_r(c[j]);
                yt[j] = h[j];
            }
        }
    }
}

/* Scratch floats needed by dlo_forward. */
long dlo_scratch_size(int M, int H, int K0) { return (long)M * 8 * H + 2L * M * 2 * H + 6L * H + (long)M * K0; }

/* Write the row-major matrix src (K, N) into dst in the panelled layout (panelled(K, N) floats). */
void dlo_pack(int K, int N, const float *restrict src, float *restrict dst) {
    for (int p = 0; p < panels(N); p++)
        for (int k = 0; k < K; k++)
            for (int j = 0; j < PW; j++) {
                const int c = p * PW + j;
                dst[((long)p * K + k) * PW + j] = c < N ? src[(long)k * N + c] : 0.0f;
            }
}

/* Floats a panelled (K, N) matrix takes (for the caller's buffer layout). */
long dlo_panelled(int K, int N) { return panelled(K, N); }

/* out (B, S) = states[:, M-1] + head(bi-LSTM(states, commands)).
 * states (B, M, S), commands (B, MC, A) with MC >= M (the first M steps are used). */
void dlo_forward(int B, int M, int S, int A, int MC, int H, int L, int O, const float *restrict states,
                 const float *restrict commands, const float *restrict packed, float *restrict out,
                 float *restrict scratch) {
    float *pre = scratch;                        /* M * 8H */
    float *ya = pre + (long)M * 8 * H;           /* M * 2H */
    float *yb = ya + (long)M * 2 * H;            /* M * 2H */
    float *rec = yb + (long)M * 2 * H;           /* 6H */
    float *xin = rec + 6L * H;                   /* M * (S + A) */
    for (int b = 0; b < B; b++) {
        const float *sb = states + (long)b * M * S;
        const float *ub = commands + (long)b * MC * A;
        const float *p = packed;
        const float *x = 0;
        float *y = ya;
        for (int l = 0; l < L; l++) {
            const int K = l == 0 ? S + A : 2 * H;
            const float *w_ih = p, *bias = p + panelled(K, 8 * H);
            const float *whf = bias + 8 * H, *whb = whf + panelled(H, 4 * H);
            p = whb + panelled(H, 4 * H);
            for (int t = 0; t < M; t++) memcpy(pre + (long)t * 8 * H, bias, sizeof(float) * 8 * H);
            if (l == 0) {  /* the input rows [X_t, U_t], gathered */
                for (int t = 0; t < M; t++) {
                    memcpy(xin + (long)t * K, sb + (long)t * S, sizeof(float) * S);
                    memcpy(xin + (long)t * K + S, ub + (long)t * A, sizeof(float) * A);
                }
                proj_acc(M, K, 8 * H, xin, K, w_ih, pre);
            } else {
                proj_acc(M, K, 8 * H, x, 2 * H, w_ih, pre);
            }
            recurrence(M, H, pre, whf, whb, y, rec);
            x = y;
            y = (y == ya) ? yb : ya;
        }
        const float *w_head = p, *b_head = p + panelled(M * 2 * H, O);
        float *ob = out + (long)b * O;
        const float *last = sb + (long)(M - 1) * S;
        for (int j = 0; j < O; j++) ob[j] = b_head[j];
        gemv_acc(M * 2 * H, O, x, w_head, ob);
        for (int j = 0; j < O; j++) ob[j] += last[j];
    }
}
