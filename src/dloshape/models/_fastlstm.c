/* The whole forward pass of the time-series bi-LSTM for small batches, in one call.
 *
 * Compiled at install time once per instruction-set path (setup.py; dloshape.models.kernel_build),
 * else on first use by dloshape.models.native (gcc/cc -O3 -march=native -ffast-math); loaded
 * with ctypes. Plain C loops written so the compiler vectorises them: every inner loop runs over a
 * contiguous row of weights, four weight rows at a time, so the accumulators are read and written
 * a quarter as often. Weights come packed in one float32 buffer (packed by FastTimeSeries.refresh;
 * the layout is dloshape.models.packing's, and dlo_head_offset / dlo_extras_offset below export it):
 * per layer  w_ih forward (K_l, 4H) | w_ih backward (K_l, 4H) | bias (8H, forward first) |
 *            w_hh forward (H, 4H) | w_hh backward (H, 4H),
 * then       w_head (M * 2H, O) | b_head (O); every matrix panelled (below), a bias plain.
 * Gate order is PyTorch's (i, f, g, o). Normalisation is folded into the first projection and the
 * head by the caller.
 *
 * bfloat16 on AMX (where the compiler targets a CPU with AMX-BF16, i.e. -march=native on such a CPU,
 * and dlo_amx_init has asked Linux for the tile state): every matrix product of the forward pass
 * (input projections, recurrences, head) runs as TDPBF16PS on 16x16 float32 tiles, bfloat16 inputs
 * and weights, float32 accumulation; gates, cell state, biases and the residual stay float32. The
 * weights then also come packed for the tiles (dlo_amx_pack): per layer and direction, forward
 * first, [W_ih; W_hh] as one matrix (each part's rows padded to 32), then the head; dlo_forward
 * takes that buffer, and with a null buffer it runs the float32 path. On a population (more than
 * DP_ROWS samples; with a shared history, more than DP_ROWS besides the first and more than
 * DP_ROWS frames) each step's input projection is fused into the recurrence (recurrence_fused).
 * The bfloat16 path does not fold the normalisation into the first layer: raw node positions rounded
 * to bfloat16 would lose millimetres, so the inputs are normalised in float32 first; the float32
 * buffer then ends with
 * input mean (K_0) | 1 / input std (K_0) | the first layer's unfolded bias (8H), and the first
 * layer's bfloat16 weights are the unfolded ones.
 *
 * bfloat16 without AMX (where the compiler targets AVX512-BF16 but not AMX: a Zen 4/5, or an AMX
 * CPU built with -mno-amx-tile): the same packed weights and the same float32 parts, every product
 * as VDPBF16PS dot products (bf16_dp_into, bf16_dp_rows), no tiles and no fused projections.
 * dlo_isa() names the path a build runs.
 *
 * With two threads (dlo_forward's last argument 2, after dlo_start_worker) the two directions of
 * every layer run on two cores at once (each core then keeps its half of the weights in its own L2
 * cache) and meet at a barrier after each layer; the head is split by output columns. The second
 * thread is started once and spins briefly between calls before it sleeps.
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include <sched.h>
#include <time.h>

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

#if defined(__AVX512F__) || !(defined(__x86_64__) || defined(__i386__))
/* AVX-512 (and other targets): 16-float vectors are the CPU's own. */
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
                              float *restrict pre, long ldo) {                                        \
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
                add_panel(pre + (long)r * ldo, N, p, a[r]);                                           \
                add_panel(pre + (long)r * ldo, N, p + 1, b[r]);                                       \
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
            for (int r = 0; r < R; r++) add_panel(pre + (long)r * ldo, N, p, a[r]);                   \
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

/* pre (M, N; row stride ldo) += x (M, K; row stride ldx) @ w (K, N; panelled), eight rows at a time. */
static void proj_acc(int M, int K, int N, const float *restrict x, long ldx, const float *restrict w,
                     float *restrict pre, long ldo) {
    for (int t = 0; t < M; t += 8) {
        const int r = M - t < 8 ? M - t : 8;
        const float *xt = x + (long)t * ldx;
        float *pt = pre + (long)t * ldo;
        switch (r) {
            case 1: proj_rows_1(K, N, xt, ldx, w, pt, ldo); break;
            case 2: proj_rows_2(K, N, xt, ldx, w, pt, ldo); break;
            case 3: proj_rows_3(K, N, xt, ldx, w, pt, ldo); break;
            case 4: proj_rows_4(K, N, xt, ldx, w, pt, ldo); break;
            case 5: proj_rows_5(K, N, xt, ldx, w, pt, ldo); break;
            case 6: proj_rows_6(K, N, xt, ldx, w, pt, ldo); break;
            case 7: proj_rows_7(K, N, xt, ldx, w, pt, ldo); break;
            default: proj_rows_8(K, N, xt, ldx, w, pt, ldo); break;
        }
    }
}


#else
/* Without AVX-512 (AVX2, 16 ymm registers): the same panels, each read as two 8-float halves.
 * GCC lowers a 16-float vector on such a CPU through the stack (every accumulation a store and a
 * reload), so these loops are written in the CPU's own 8-lane vectors instead, with no more
 * accumulators than fit the registers. */
typedef float v8 __attribute__((vector_size(8 * sizeof(float))));
typedef float v8u __attribute__((vector_size(8 * sizeof(float)), aligned(4), may_alias));

static inline v8 load8(const float *p) { return *(const v8u *)p; }

/* Adds a finished half panel (columns 16p + 8 half ..) to an output row, where it has columns. */
static inline void add_half(float *restrict out, int N, int p, int half, v8 s) {
    const int c0 = p * PW + half * 8;
    const int cols = N - c0 < 8 ? N - c0 : 8;
    for (int j = 0; j < cols; j++) out[c0 + j] += s[j];
}

/* acc (N) += x (K) @ w (K, N; panelled): two panels at a time, two partial sums per half panel
 * (eight FMA chains). */
static void gemv_acc(int K, int N, const float *restrict x, const float *restrict w, float *restrict acc) {
    const int np = panels(N);
    int p = 0;
    for (; p + 2 <= np; p += 2) {
        const float *restrict wa = w + (long)p * K * PW, *restrict wb = wa + (long)K * PW;
        v8 a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0}, b0 = {0}, b1 = {0}, b2 = {0}, b3 = {0};
        int k = 0;
        for (; k + 2 <= K; k += 2) {
            const float x0 = x[k], x1 = x[k + 1];
            const long r0 = (long)k * PW, r1 = r0 + PW;
            a0 += x0 * load8(wa + r0);
            a1 += x0 * load8(wa + r0 + 8);
            b0 += x0 * load8(wb + r0);
            b1 += x0 * load8(wb + r0 + 8);
            a2 += x1 * load8(wa + r1);
            a3 += x1 * load8(wa + r1 + 8);
            b2 += x1 * load8(wb + r1);
            b3 += x1 * load8(wb + r1 + 8);
        }
        for (; k < K; k++) {
            const long r0 = (long)k * PW;
            a0 += x[k] * load8(wa + r0);
            a1 += x[k] * load8(wa + r0 + 8);
            b0 += x[k] * load8(wb + r0);
            b1 += x[k] * load8(wb + r0 + 8);
        }
        add_half(acc, N, p, 0, a0 + a2);
        add_half(acc, N, p, 1, a1 + a3);
        add_half(acc, N, p + 1, 0, b0 + b2);
        add_half(acc, N, p + 1, 1, b1 + b3);
    }
    if (p < np) {
        const float *restrict wa = w + (long)p * K * PW;
        v8 a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0};
        int k = 0;
        for (; k + 2 <= K; k += 2) {
            const long r0 = (long)k * PW, r1 = r0 + PW;
            a0 += x[k] * load8(wa + r0);
            a1 += x[k] * load8(wa + r0 + 8);
            a2 += x[k + 1] * load8(wa + r1);
            a3 += x[k + 1] * load8(wa + r1 + 8);
        }
        for (; k < K; k++) {
            a0 += x[k] * load8(wa + (long)k * PW);
            a1 += x[k] * load8(wa + (long)k * PW + 8);
        }
        add_half(acc, N, p, 0, a0 + a2);
        add_half(acc, N, p, 1, a1 + a3);
    }
}

/* pre (R, N) += x (R, K) @ w (K, N; panelled) for R <= 6 rows, one panel at a time: 2 R
 * accumulators and the panel row's two halves stay in the 16 registers. */
#define PROJ_ROWS(R)                                                                                  \
    static void proj_rows_##R(int K, int N, const float *restrict x, long ldx, const float *restrict w, \
                              float *restrict pre, long ldo) {                                        \
        const int np = panels(N);                                                                     \
        for (int p = 0; p < np; p++) {                                                                \
            const float *restrict wa = w + (long)p * K * PW;                                          \
            v8 lo[R], hi[R];                                                                          \
            for (int r = 0; r < R; r++) lo[r] = hi[r] = (v8){0};                                      \
            for (int k = 0; k < K; k++) {                                                             \
                const v8 vl = load8(wa + (long)k * PW), vh = load8(wa + (long)k * PW + 8);            \
                for (int r = 0; r < R; r++) {                                                         \
                    const float xr = x[r * ldx + k];                                                  \
                    lo[r] += xr * vl;                                                                 \
                    hi[r] += xr * vh;                                                                 \
                }                                                                                     \
            }                                                                                         \
            for (int r = 0; r < R; r++) {                                                             \
                add_half(pre + (long)r * ldo, N, p, 0, lo[r]);                                        \
                add_half(pre + (long)r * ldo, N, p, 1, hi[r]);                                        \
            }                                                                                         \
        }                                                                                             \
    }
PROJ_ROWS(1)
PROJ_ROWS(2)
PROJ_ROWS(3)
PROJ_ROWS(4)
PROJ_ROWS(5)
PROJ_ROWS(6)

/* pre (M, N; row stride ldo) += x (M, K; row stride ldx) @ w (K, N; panelled), six rows at a time. */
static void proj_acc(int M, int K, int N, const float *restrict x, long ldx, const float *restrict w,
                     float *restrict pre, long ldo) {
    for (int t = 0; t < M; t += 6) {
        const int r = M - t < 6 ? M - t : 6;
        const float *xt = x + (long)t * ldx;
        float *pt = pre + (long)t * ldo;
        switch (r) {
            case 1: proj_rows_1(K, N, xt, ldx, w, pt, ldo); break;
            case 2: proj_rows_2(K, N, xt, ldx, w, pt, ldo); break;
            case 3: proj_rows_3(K, N, xt, ldx, w, pt, ldo); break;
            case 4: proj_rows_4(K, N, xt, ldx, w, pt, ldo); break;
            case 5: proj_rows_5(K, N, xt, ldx, w, pt, ldo); break;
            default: proj_rows_6(K, N, xt, ldx, w, pt, ldo); break;
        }
    }
}
#endif

/* ---- bfloat16 on AMX tiles ------------------------------------------------------------------ */
#include <stdint.h>

static inline int pad_to(int n, int q) { return (n + q - 1) / q * q; }

/* bfloat16 halves one (K, N) matrix takes packed for the tiles: K padded to 32, N to 32 (an even
 * number of 16-column tiles, so the kernel always works on pairs). */
long dlo_amx_size(int K, int N) { return (long)pad_to(K, 32) * pad_to(N, 32); }

/* Round-to-nearest-even float32 -> bfloat16 (weights and activations are finite). */
static inline uint16_t to_bf16(float v) {
    union { float f; uint32_t u; } x = {v};
    return (uint16_t)((x.u + 0x7fffu + ((x.u >> 16) & 1u)) >> 16);
}

/* Packs w (K, N; row-major float32) for TDPBF16PS: tile (nt, kt) is rows k = 32 kt .. 32 kt + 31
 * and columns 16 nt .. 16 nt + 15 in the pair-interleaved ("VNNI") order the instruction reads,
 * [kp][n][2] = w[32 kt + 2 kp + e][16 nt + n], 1 KiB per tile; the tiles of one column block are
 * contiguous ([nt][kt]). Padding is zero. */
void dlo_amx_pack(int K, int N, const float *w, uint16_t *out) {
    const int KT = pad_to(K, 32) / 32, NT = pad_to(N, 32) / 16;
    for (int nt = 0; nt < NT; nt++)
        for (int kt = 0; kt < KT; kt++) {
            uint16_t *tile = out + ((long)nt * KT + kt) * 512;
            for (int kp = 0; kp < 16; kp++)
                for (int n = 0; n < 16; n++)
                    for (int e = 0; e < 2; e++) {
                        const int k = 32 * kt + 2 * kp + e, col = 16 * nt + n;
                        tile[(kp * 16 + n) * 2 + e] = k < K && col < N ? to_bf16(w[(long)k * N + col]) : 0;
                    }
        }
}

/* Which bfloat16 path is compiled in: AMX tiles (DLO_AMX, which implies DLO_BF16: the few-row
 * products and the gates use AVX512-BF16 and AVX-512 beside the tiles), AVX512-BF16 dot products
 * alone (DLO_BF16 without DLO_AMX: a CPU with AVX512-BF16 and no AMX, e.g. AMD Zen 4/5, or an AMX
 * CPU built with -mno-amx-tile), or none (the float32 path only). */
#if defined(DLO_EMULATE_BF16)
/* a test build: the AVX512-BF16 path on plain-C stand-ins for its intrinsics (the header named by
 * the macro: tests/models/avx512bf16_emulation.h), so its logic is tested on any CPU */
#include DLO_EMULATE_BF16
#define DLO_BF16 1
#define DLO_AMX 0
#elif defined(__AVX512BF16__) && defined(__AVX512F__)
#define DLO_BF16 1
#if defined(__AMX_TILE__) && defined(__AMX_BF16__)
#define DLO_AMX 1
#else
#define DLO_AMX 0
#endif
#else
#define DLO_BF16 0
#define DLO_AMX 0
#endif

/* The instruction-set path this build runs (dloshape.models.native.KERNEL_ISAS names them). */
int dlo_isa(void) {
#if DLO_AMX
    return 4;
#elif DLO_BF16
    return 3;
#elif defined(__AVX512F__)
    return 2;
#elif defined(__AVX2__) && defined(__FMA__)
    return 1;
#else
    return 0;
#endif
}

#if DLO_BF16 && !defined(DLO_EMULATE_BF16)
#include <immintrin.h>
#endif

#if DLO_AMX
#include <sys/syscall.h>
#include <unistd.h>

#define ARCH_GET_XCOMP_PERM 0x1022
#define ARCH_REQ_XCOMP_PERM 0x1023
#define XFEATURE_XTILEDATA 18

/* Asks Linux for the AMX tile state (once per process); 1 when the tiles may be used. */
int dlo_amx_init(void) {
    unsigned long bitmask = 0;
    if (syscall(SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) != 0) return 0;
    if (syscall(SYS_arch_prctl, ARCH_GET_XCOMP_PERM, &bitmask) != 0) return 0;
    return (bitmask & (1ul << XFEATURE_XTILEDATA)) != 0;
}

typedef struct {
    uint8_t palette, start_row, reserved[14];
    uint16_t colsb[16];
    uint8_t rows[16];
} tilecfg_t;

/* Every tile 16 rows x 64 bytes: C tiles 16x16 float32, A 16x32 and B 16x(16x2) bfloat16. */
static void amx_configure(void) {
    tilecfg_t cfg;
    memset(&cfg, 0, sizeof cfg);
    cfg.palette = 1;
    for (int t = 0; t < 8; t++) cfg.colsb[t] = 64, cfg.rows[t] = 16;
    _tile_loadconfig(&cfg);
}

#else
int dlo_amx_init(void) { return 0; }
#endif

#if DLO_BF16
/* a (MP, pad32(K); row stride lda halves) bfloat16 = x (M, K; row stride ldx), rounded to nearest
 * even, zero padded. */
static void to_bf16_rows(int M, int MP, int K, const float *restrict x, long ldx, uint16_t *restrict a, long lda) {
    const int KP = pad_to(K, 32);
    for (int r = 0; r < MP; r++) {
        uint16_t *row = a + (long)r * lda;
        if (r >= M) {
            memset(row, 0, sizeof(uint16_t) * KP);
            continue;
        }
        const float *xr = x + (long)r * ldx;
        for (int k = 0; k < KP; k += 32) {
            const int n0 = K - k < 16 ? (K - k > 0 ? K - k : 0) : 16;
            const int n1 = K - k - 16 < 16 ? (K - k - 16 > 0 ? K - k - 16 : 0) : 16;
            const __m512 lo = _mm512_maskz_loadu_ps((__mmask16)((1u << n0) - 1u), xr + k);
            const __m512 hi = _mm512_maskz_loadu_ps((__mmask16)((1u << n1) - 1u), xr + k + 16);
            _mm512_storeu_si512((void *)(row + k), (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
        }
    }
}

/* Few rows (a batch of one: the recurrence's single h, the head): a tile of 16 rows would be mostly
 * padding, so the same packed weights feed AVX512-BF16 dot products instead (VDPBF16PS: 16 columns x
 * one pair of k per instruction; a tile row of the packing is exactly one such vector).
 * cout = cin + x @ w (a null cin: zero), only the N real columns written. */
#define DP_ROWS 4
static void bf16_dp_into(int M, int K, int N, const float *x, long ldx, const uint16_t *restrict w, int KTW,
                         const float *cin, long ldcin, float *cout, long ldcout, uint16_t *restrict a) {
    const int KP = pad_to(K, 32), NT = (N + 15) / 16;
    to_bf16_rows(M, M, K, x, ldx, a, KP);
    for (int n0 = 0; n0 < NT; n0 += 4) {  /* four column tiles at a time: four independent chains */
        const int nb = NT - n0 < 4 ? NT - n0 : 4;
        __mmask16 mask[4];
        for (int i = 0; i < 4; i++) {
            const int cols = i < nb ? (N - 16 * (n0 + i) < 16 ? N - 16 * (n0 + i) : 16) : 0;
            mask[i] = (__mmask16)((1u << cols) - 1u);
        }
        const uint16_t *w0 = w + (long)n0 * KTW * 512;
        const long step = (long)KTW * 512;  /* one column tile to the next */
        for (int r = 0; r < M; r++) {
            const uint32_t *xr = (const uint32_t *)(a + (long)r * KP);
            __m512 acc[4];
            for (int i = 0; i < 4; i++)
                acc[i] = cin ? _mm512_maskz_loadu_ps(mask[i], cin + r * ldcin + 16 * (n0 + i)) : _mm512_setzero_ps();
            if (nb == 4) {  /* eight chains: even and odd pairs of k into separate sums (KP / 2 is even) */
                __m512 odd[4] = {_mm512_setzero_ps(), _mm512_setzero_ps(), _mm512_setzero_ps(), _mm512_setzero_ps()};
                for (int kp = 0; kp < KP / 2; kp += 2) {
                    const __m512bh xv = (__m512bh)_mm512_set1_epi32((int)xr[kp]);
                    const __m512bh xw = (__m512bh)_mm512_set1_epi32((int)xr[kp + 1]);
                    const uint16_t *wk = w0 + (long)kp * 32;
                    for (int i = 0; i < 4; i++) {
                        acc[i] = _mm512_dpbf16_ps(acc[i], xv, (__m512bh)_mm512_loadu_si512((const void *)(wk + i * step)));
                        odd[i] = _mm512_dpbf16_ps(odd[i], xw, (__m512bh)_mm512_loadu_si512((const void *)(wk + i * step + 32)));
                    }
                }
                for (int i = 0; i < 4; i++) acc[i] = _mm512_add_ps(acc[i], odd[i]);
            } else {
                for (int kp = 0; kp < KP / 2; kp++) {
                    const __m512bh xv = (__m512bh)_mm512_set1_epi32((int)xr[kp]);
                    for (int i = 0; i < nb; i++)
                        acc[i] = _mm512_dpbf16_ps(acc[i], xv, (__m512bh)_mm512_loadu_si512(
                                                                  (const void *)(w0 + i * step + (long)kp * 32)));
                }
            }
            float *co = cout + r * ldcout + 16 * n0;
            for (int i = 0; i < nb; i++) _mm512_mask_storeu_ps(co + 16 * i, mask[i], acc[i]);
        }
    }
}

#if !DLO_AMX
/* Many rows without the tiles (AVX512-BF16 alone): the same packed weights, four column tiles
 * loaded once per pair of k for four rows at a time: sixteen independent VDPBF16PS chains in
 * registers (16 accumulators, 4 weight vectors, 1 broadcast of 32). cout = cin + x @ w, only the N
 * real columns written. */
static void bf16_dp_rows(int M, int K, int N, const float *x, long ldx, const uint16_t *restrict w, int KTW,
                         const float *cin, long ldcin, float *cout, long ldcout, uint16_t *restrict a) {
    const int KP = pad_to(K, 32), NT = (N + 15) / 16;
    const long step = (long)KTW * 512;  /* one column tile to the next */
    to_bf16_rows(M, M, K, x, ldx, a, KP);
    for (int n0 = 0; n0 < NT; n0 += 4) {
        const int nb = NT - n0 < 4 ? NT - n0 : 4;
        __mmask16 mask[4];
        const uint16_t *wt[4];
        for (int i = 0; i < 4; i++) {
            const int cols = i < nb ? (N - 16 * (n0 + i) < 16 ? N - 16 * (n0 + i) : 16) : 0;
            mask[i] = (__mmask16)((1u << cols) - 1u);
            /* a missing column tile reads the first one again (its sums are never stored): no read
             * past the packed matrix */
            wt[i] = w + (long)(n0 + (i < nb ? i : 0)) * step;
        }
        for (int r0 = 0; r0 < M; r0 += 4) {
            const int rb = M - r0 < 4 ? M - r0 : 4;
            const uint32_t *xr[4];
            __m512 acc[4][4];
            for (int r = 0; r < 4; r++) {
                xr[r] = (const uint32_t *)(a + (long)(r0 + (r < rb ? r : 0)) * KP);  /* likewise a missing row */
                for (int i = 0; i < 4; i++)
                    acc[r][i] = cin && r < rb ? _mm512_maskz_loadu_ps(mask[i], cin + (long)(r0 + r) * ldcin + 16 * (n0 + i))
                                              : _mm512_setzero_ps();
            }
            for (int kp = 0; kp < KP / 2; kp++) {
                __m512bh wv[4];
                for (int i = 0; i < 4; i++) wv[i] = (__m512bh)_mm512_loadu_si512((const void *)(wt[i] + (long)kp * 32));
                for (int r = 0; r < 4; r++) {
                    const __m512bh xv = (__m512bh)_mm512_set1_epi32((int)xr[r][kp]);
                    for (int i = 0; i < 4; i++) acc[r][i] = _mm512_dpbf16_ps(acc[r][i], xv, wv[i]);
                }
            }
            for (int r = 0; r < rb; r++) {
                float *co = cout + (long)(r0 + r) * ldcout + 16 * n0;
                for (int i = 0; i < nb; i++) _mm512_mask_storeu_ps(co + 16 * i, mask[i], acc[r][i]);
            }
        }
    }
}

/* cout = cin + x (M, K; row stride ldx) @ w (K, N; packed, KTW k-tiles per column tile) without
 * tiles: few rows as on AMX (bf16_dp_into), more four at a time (bf16_dp_rows). a: scratch. */
static void bf16_gemm_into(int M, int K, int N, const float *x, long ldx, const uint16_t *restrict w, int KTW,
                           const float *cin, long ldcin, float *cout, long ldcout, uint16_t *restrict a) {
    if (M <= DP_ROWS) bf16_dp_into(M, K, N, x, ldx, w, KTW, cin, ldcin, cout, ldcout, a);
    else bf16_dp_rows(M, K, N, x, ldx, w, KTW, cin, ldcin, cout, ldcout, a);
}

/* out (M, N; row stride ldo) += x @ w: in place (the dot products write only the real columns). */
static void bf16_gemm(int M, int K, int N, const float *restrict x, long ldx, const uint16_t *restrict w,
                      float *restrict out, long ldo, uint16_t *restrict a, float *restrict c) {
    (void)c;
    bf16_gemm_into(M, K, N, x, ldx, w, pad_to(K, 32) / 32, out, ldo, out, ldo, a);
}

#else
/* cout = cin + a (M rows of KT k-tiles; row stride lda halves) @ w (packed by dlo_amx_pack, KTW
 * k-tiles per column tile: w may be the first k-tiles and columns of a larger packed matrix), for
 * buffers padded to 16 rows and 32 columns. The accumulator tiles start from cin (row stride ldcin
 * floats; 0 repeats one row, a bias; a null cin starts them at zero) and are stored to cout
 * (ldcout), so no pass over the result follows. Works on 32 x 32 blocks: four accumulator tiles,
 * two A and two B tiles. */
static void amx_tiles(int M, int KT, int KTW, int N, const uint16_t *restrict a, long lda, const uint16_t *restrict w,
                      const float *cin, long ldcin, float *cout, long ldcout) {
    const int MP = pad_to(M, 16), NP = pad_to(N, 32);
    const long sa = lda * 2, si = ldcin * 4, so = ldcout * 4;
    for (int m0 = 0; m0 < MP; m0 += 32) {
        const int two = MP - m0 >= 32;  /* a 32-row block, or the last 16 rows (M % 32 <= 16) */
        for (int n0 = 0; n0 < NP; n0 += 32) {
            const uint16_t *w0 = w + (long)(n0 / 16) * KTW * 512, *w1 = w0 + (long)KTW * 512;
            const uint16_t *a0 = a + (long)m0 * lda, *a1 = a0 + 16L * lda;
            if (cin) {
                const float *i0 = cin + m0 * ldcin + n0, *i1 = i0 + 16 * ldcin;
                _tile_loadd(0, i0, si);
                _tile_loadd(1, i0 + 16, si);
                if (two) {
                    _tile_loadd(2, i1, si);
                    _tile_loadd(3, i1 + 16, si);
                }
            } else {
                _tile_zero(0);
                _tile_zero(1);
                _tile_zero(2);
                _tile_zero(3);
            }
            for (int kt = 0; kt < KT; kt++) {
                _tile_loadd(4, a0 + kt * 32, sa);
                _tile_loadd(6, w0 + (long)kt * 512, 64);
                _tile_loadd(7, w1 + (long)kt * 512, 64);
                _tile_dpbf16ps(0, 4, 6);
                _tile_dpbf16ps(1, 4, 7);
                if (two) {
                    _tile_loadd(5, a1 + kt * 32, sa);
                    _tile_dpbf16ps(2, 5, 6);
                    _tile_dpbf16ps(3, 5, 7);
                }
            }
            float *o0 = cout + m0 * ldcout + n0, *o1 = o0 + 16 * ldcout;
            _tile_stored(0, o0, so);
            _tile_stored(1, o0 + 16, so);
            if (two) {
                _tile_stored(2, o1, so);
                _tile_stored(3, o1 + 16, so);
            }
        }
    }
}

/* cout = cin + x (M, K; row stride ldx) @ w (K, N; packed, KTW k-tiles per column tile), as
 * amx_tiles; few rows go to bf16_dp_into. a: scratch for the bfloat16 rows. */
static void bf16_gemm_into(int M, int K, int N, const float *x, long ldx, const uint16_t *restrict w, int KTW,
                          const float *cin, long ldcin, float *cout, long ldcout, uint16_t *restrict a) {
    if (M <= DP_ROWS) {
        bf16_dp_into(M, K, N, x, ldx, w, KTW, cin, ldcin, cout, ldcout, a);
        return;
    }
    const int KP = pad_to(K, 32);
    to_bf16_rows(M, pad_to(M, 16), K, x, ldx, a, KP);
    amx_tiles(M, KP / 32, KTW, N, a, KP, w, cin, ldcin, cout, ldcout);
}

/* out (M, N; row stride ldo) += x @ w into an unpadded output (the head writes the caller's tensor):
 * the product goes to the padded scratch c first, then is added. a, c: scratch. */
static void bf16_gemm(int M, int K, int N, const float *restrict x, long ldx, const uint16_t *restrict w,
                     float *restrict out, long ldo, uint16_t *restrict a, float *restrict c) {
    const int KTW = pad_to(K, 32) / 32;
    if (M <= DP_ROWS) {
        bf16_dp_into(M, K, N, x, ldx, w, KTW, out, ldo, out, ldo, a);
        return;
    }
    const int NP = pad_to(N, 32);
    bf16_gemm_into(M, K, N, x, ldx, w, KTW, 0, 0, c, NP, a);
    for (int r = 0; r < M; r++) {
        float *restrict o = out + (long)r * ldo;
        const float *restrict cr = c + (long)r * NP;
        for (int q = 0; q < N; q++) o[q] += cr[q];
    }
}

#endif  /* DLO_AMX: the tiles */

/* tanh_r on 16 lanes, its division as a reciprocal estimate refined by one Newton step (relative
 * error ~1e-7 either way, far below bfloat16's; VDIVPS is the gates' bottleneck otherwise). */
static inline __m512 tanh_v(__m512 v) {
    const __m512 lim = _mm512_set1_ps(7.90531110763549805f);
    v = _mm512_min_ps(_mm512_max_ps(v, _mm512_sub_ps(_mm512_setzero_ps(), lim)), lim);
    const __m512 v2 = _mm512_mul_ps(v, v);
    __m512 p = _mm512_fmadd_ps(v2, _mm512_set1_ps(-2.76076847742355e-16f), _mm512_set1_ps(2.00018790482477e-13f));
    p = _mm512_fmadd_ps(p, v2, _mm512_set1_ps(-8.60467152213735e-11f));
    p = _mm512_fmadd_ps(p, v2, _mm512_set1_ps(5.12229709037114e-08f));
    p = _mm512_fmadd_ps(p, v2, _mm512_set1_ps(1.48572235717979e-05f));
    p = _mm512_fmadd_ps(p, v2, _mm512_set1_ps(6.37261928875436e-04f));
    p = _mm512_fmadd_ps(p, v2, _mm512_set1_ps(4.89352455891786e-03f));
    __m512 q = _mm512_fmadd_ps(v2, _mm512_set1_ps(1.19825839466702e-06f), _mm512_set1_ps(1.18534705686654e-04f));
    q = _mm512_fmadd_ps(q, v2, _mm512_set1_ps(2.26843463243900e-03f));
    q = _mm512_fmadd_ps(q, v2, _mm512_set1_ps(4.89352518554385e-03f));
    __m512 r = _mm512_rcp14_ps(q);
    r = _mm512_mul_ps(r, _mm512_fnmadd_ps(q, r, _mm512_set1_ps(2.0f)));
    return _mm512_mul_ps(_mm512_mul_ps(v, p), r);
}

static inline __mmask16 tail16(int left) { return left >= 16 ? (__mmask16)0xffff : (__mmask16)((1u << left) - 1u); }

/* The gates of one sample (the bfloat16 path): z (4H) pre-activations in, c and h updated, y = h. */
static void gates_v(int H, int first, float *restrict z, float *restrict c, float *restrict h, float *restrict y) {
    const __m512 half = _mm512_set1_ps(0.5f);
    for (int j = 0; j < H; j += 16) {
        const __mmask16 m = tail16(H - j);
        const __m512 i = _mm512_fmadd_ps(half, tanh_v(_mm512_mul_ps(half, _mm512_maskz_loadu_ps(m, z + j))), half);
        const __m512 g = tanh_v(_mm512_maskz_loadu_ps(m, z + 2 * H + j));
        const __m512 o = _mm512_fmadd_ps(half, tanh_v(_mm512_mul_ps(half, _mm512_maskz_loadu_ps(m, z + 3 * H + j))),
                                         half);
        __m512 cv = _mm512_mul_ps(i, g);
        if (!first) {
            const __m512 f = _mm512_fmadd_ps(half, tanh_v(_mm512_mul_ps(half, _mm512_maskz_loadu_ps(m, z + H + j))),
                                             half);
            cv = _mm512_fmadd_ps(f, _mm512_maskz_loadu_ps(m, c + j), cv);
        }
        _mm512_mask_storeu_ps(c + j, m, cv);
        const __m512 hv = _mm512_mul_ps(o, tanh_v(cv));
        _mm512_mask_storeu_ps(h + j, m, hv);
        _mm512_mask_storeu_ps(y + j, m, hv);
    }
}
#endif  /* DLO_BF16 */

/* Halves of bfloat16 scratch (A operand) and floats (C blocks) one lane needs for B samples. */
static inline long amx_a_scratch(int B, int M, int H, int K0) {
    const int KX = pad_to(K0 > 2 * H ? K0 : 2 * H, 32);
    const long proj = (long)pad_to(B * M, 32) * KX, fused = (long)pad_to(B, 32) * (KX + pad_to(H, 32));
    const long head = (long)pad_to(B, 32) * pad_to(M * 2 * H, 32);
    const long most = proj > fused ? proj : fused;
    return most > head ? most : head;
}
static inline long amx_c_scratch(int B, int M, int H, int K0) {
    return (long)pad_to(B * M, 32) * pad_to(4 * H > K0 ? 4 * H : K0, 32);
}

/* The bfloat16 side of a lane: its packed weights (null: the float32 path) and its scratch. */
typedef struct {
    const uint16_t *w;
    uint16_t *a;
    float *c;
} bf16_t;

/* out (M, N; ldo) += x (M, K; ldx) @ W, W given float32-panelled (w32) and, for the bfloat16 path,
 * packed for the tiles (q.w non-null: wq). */
static void matmul_acc(int M, int K, int N, const float *restrict x, long ldx, const float *restrict w32,
                       const uint16_t *wq, const bf16_t *q, float *restrict out, long ldo) {
#if DLO_BF16
    if (q->w) {
        bf16_gemm(M, K, N, x, ldx, wq, out, ldo, q->a, q->c);
        return;
    }
#else
    (void)wq;
    (void)q;
#endif
    if (M == 1) gemv_acc(K, N, x, w32, out);
    else proj_acc(M, K, N, x, ldx, w32, out, ldo);
}

/* Floats one panelled (K, N) matrix takes. */
static inline long panelled(int K, int N) { return (long)panels(N) * K * PW; }

/* The forward direction's shared prefix is done (P steps run for sample 0 alone): every other
 * sample starts from sample 0's h and c, and gets its outputs of those steps (y: (B, M, 2H), this
 * direction's H columns from col). */
static void hand_over_prefix(int B, int M, int H, int P, int col, float *restrict y, float *restrict h,
                             float *restrict c) {
    for (int b = 1; b < B; b++) {
        memcpy(h + (long)b * H, h, sizeof(float) * H);
        memcpy(c + (long)b * H, c, sizeof(float) * H);
        for (int u = 0; u < P; u++)
            memcpy(y + ((long)b * M + u) * 2 * H + col, y + (long)u * 2 * H + col, sizeof(float) * H);
    }
}

/* One direction of one layer for B samples. pre (B, M, 4H): that direction's input projections
 * plus biases; writes y[b, t, col .. col + H) (y is (B, M, 2H)). z: B x 4H, h and c: B x H scratch.
 * With one sample the h @ W_hh product is a matrix-vector product (eight FMA chains over two
 * panels); with several it is a small matrix product, eight rows at a time.
 * P > 0 (a shared prefix, the first layer of an MPC population): the first P time steps of every
 * sample are sample 0's, and pre holds them only in sample 0's rows. The forward direction then
 * runs those steps for sample 0 alone and hands its h, c and outputs to the others; the backward
 * direction reads sample 0's rows there. */
static void recurrence(int B, int M, int H, int dir, int P, const float *restrict pre, long ld,
                       const float *restrict whh, const uint16_t *whq, int ktw, const bf16_t *q, float *restrict y,
                       float *restrict z, float *restrict h, float *restrict c) {
    const int col = H * dir;
    for (int s = 0; s < M; s++) {
        const int t = dir ? M - 1 - s : s;
        if (dir == 0 && P > 0 && s == P) hand_over_prefix(B, M, H, P, col, y, h, c);
        const int BS = dir == 0 && s < P ? 1 : B;  /* samples this step runs */
        const int own = t >= P;                    /* pre has this step's rows for every sample */
        const long ldp = own ? (long)M * ld : 0;
#if DLO_BF16
        if (q->w && s > 0) {  /* z = pre[:, t] + h @ W_hh on the tiles, straight from pre's rows */
            bf16_gemm_into(BS, H, 4 * H, h, H, whq, ktw, pre + (long)t * ld, ldp, z, ld, q->a);
        } else
#endif
        {
            for (int b = 0; b < BS; b++)
                memcpy(z + (long)b * ld, pre + (long)b * ldp + (long)t * ld, sizeof(float) * 4 * H);
            if (s > 0) matmul_acc(BS, H, 4 * H, h, H, whh, whq, q, z, ld);
        }
#if DLO_BF16
        if (q->w) {
            for (int b = 0; b < BS; b++)
                gates_v(H, s == 0, z + (long)b * ld, c + (long)b * H, h + (long)b * H, y + ((long)b * M + t) * 2 * H + col);
            continue;
        }
#endif
        for (int b = 0; b < BS; b++) {
            float *restrict zb = z + (long)b * ld, *restrict hb = h + (long)b * H, *restrict cb = c + (long)b * H;
            /* sigmoid(x) = (tanh(x / 2) + 1) / 2; g uses tanh */
            for (int j = 0; j < 2 * H; j++) zb[j] = 0.5f * tanh_r(0.5f * zb[j]) + 0.5f;
            for (int j = 2 * H; j < 3 * H; j++) zb[j] = tanh_r(zb[j]);
            for (int j = 3 * H; j < 4 * H; j++) zb[j] = 0.5f * tanh_r(0.5f * zb[j]) + 0.5f;
            if (s == 0) {
                for (int j = 0; j < H; j++) cb[j] = zb[j] * zb[2 * H + j];
            } else {
                for (int j = 0; j < H; j++) cb[j] = zb[H + j] * cb[j] + zb[j] * zb[2 * H + j];
            }
            float *restrict yt = y + ((long)b * M + t) * 2 * H + col;
            for (int j = 0; j < H; j++) {
                hb[j] = zb[3 * H + j] * tanh_r(cb[j]);
                yt[j] = hb[j];
            }
        }
    }
}

#if DLO_AMX
/* One direction of one layer for B > DP_ROWS samples on the tiles, the input projection fused into
 * the recurrence: at each step z = bias + [x_t, h] @ [W_ih; W_hh] in one pass over the
 * accumulators (w: the direction's packed [W_ih; W_hh], pad32(K) rows of W_ih, then W_hh), so the
 * projections of every step are never stored and read back. x (B, M, K; row stride ldx per step).
 * P > 0 (a shared prefix, as in recurrence): pre0 (M rows, ld) holds sample 0's projections; the
 * forward direction runs the first P steps for sample 0 alone, the backward one starts those steps
 * from sample 0's projection. The same float32 accumulations, in the same order, as the projection
 * followed by recurrence (the caller takes this path only where both use the tiles). */
static void recurrence_fused(int B, int M, int H, int K, int dir, int P, const float *restrict x, long ldx,
                             const uint16_t *w, const float *bias, const float *pre0, long ld, float *restrict y,
                             float *restrict z, float *restrict h, float *restrict c, uint16_t *restrict a) {
    const int KX = pad_to(K, 32), lda = KX + pad_to(H, 32), MP = pad_to(B, 16), col = H * dir;
    const uint16_t *whh = w + (long)(KX / 32) * 512;  /* the W_hh part of every column tile */
    for (int s = 0; s < M; s++) {
        const int t = dir ? M - 1 - s : s;
        if (dir == 0 && P > 0 && s == P) hand_over_prefix(B, M, H, P, col, y, h, c);
        const int BS = dir == 0 && s < P ? 1 : B;
        if (t < P) {  /* a shared step: z = sample 0's projection (every row) + h @ W_hh */
            if (s > 0) bf16_gemm_into(BS, H, 4 * H, h, H, whh, lda / 32, pre0 + (long)t * ld, 0, z, ld, a);
            else memcpy(z, pre0 + (long)t * ld, sizeof(float) * 4 * H);
        } else {
            to_bf16_rows(B, MP, K, x + (long)t * ldx, (long)M * ldx, a, lda);
            if (s > 0) to_bf16_rows(B, MP, H, h, H, a + KX, lda);
            amx_tiles(B, (s > 0 ? lda : KX) / 32, lda / 32, 4 * H, a, lda, w, bias, 0, z, ld);
        }
        for (int b = 0; b < BS; b++)
            gates_v(H, s == 0, z + (long)b * ld, c + (long)b * H, h + (long)b * H, y + ((long)b * M + t) * 2 * H + col);
    }
}
#endif

/* One lane's scratch: the gate pre-activations of every step (pre) and of the current one (z),
 * rows padded to 32 samples and 32 columns for the tiles (ld floats per row), h, c, the gathered
 * inputs, and the bfloat16 path's A operand and C blocks; every part 64-byte aligned. */
typedef struct {
    float *pre, *z, *h, *c, *xin;
    uint16_t *a;
    float *cblk;
    long ld, size;
} lane_t;

static inline long al16(long n) { return (n + 15) / 16 * 16; }

static lane_t lane_layout(int B, int M, int H, int K0, float *base) {
    lane_t l;
    const long bp = pad_to(B, 32);
    l.ld = pad_to(4 * H, 32);
    long o = 0;
    /* pre: one sample more than the padded batch: with a shared prefix the projections write the
     * rows of samples 1 .. B - 1 at a stride of M rows, and the tiles also store their padding
     * rows, up to sample pad16(B - 1) <= bp */
    l.pre = base + o, o += al16((bp + 1) * M * l.ld);
    l.z = base + o, o += al16(bp * l.ld);
    l.h = base + o, o += al16((long)B * H);
    l.c = base + o, o += al16((long)B * H);
    l.xin = base + o, o += al16((long)B * M * K0);
    l.a = (uint16_t *)(base + o), o += al16((amx_a_scratch(B, M, H, K0) + 1) / 2);
    l.cblk = base + o, o += al16(amx_c_scratch(B, M, H, K0));
    l.size = o + 16;  /* + room to align the base */
    return l;
}

static inline long lane_scratch(int B, int M, int H, int K0) { return lane_layout(B, M, H, K0, 0).size; }
static inline long shared_scratch(int B, int M, int H) { return 2L * B * M * 2 * H; }

/* Scratch floats needed by dlo_forward for up to B samples (enough for two lanes). */
long dlo_scratch_size(int B, int M, int H, int K0) { return shared_scratch(B, M, H) + 2 * lane_scratch(B, M, H, K0); }


typedef struct {
    int B, M, S, A, MC, H, L, O, lanes;
    int MS, LDO;  /* state frames per sample in `states` (>= M; the first M are used), out's row stride */
    const float *states, *commands, *packed;
    float *out, *scratch;
    const uint16_t *packed_bf16;  /* null: float32 */
    int P;  /* leading time steps every sample shares (states and commands alike; 0: none) */
} job_t;

/* A barrier for the two lanes (sense-reversing, spinning: phases last microseconds). */
static atomic_int bar_count, bar_sense;
static int lane_sense[2];

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
}

/* One turn of a wait for the other lane: spin first (phases last microseconds), then yield the core,
 * so that on an oversubscribed machine (parallel trials, a campaign beside a trial) the other lane,
 * descheduled, gets to run instead of being spun against. */
static inline void wait_turn(unsigned spins) {
    if (spins < 4096) cpu_relax();
    else sched_yield();
}

static void barrier(int lane) {
    const int sense = lane_sense[lane] = !lane_sense[lane];
    if (atomic_fetch_add_explicit(&bar_count, 1, memory_order_acq_rel) == 1) {
        atomic_store_explicit(&bar_count, 0, memory_order_relaxed);
        atomic_store_explicit(&bar_sense, sense, memory_order_release);
    } else {
        for (unsigned spins = 1; atomic_load_explicit(&bar_sense, memory_order_acquire) != sense; spins++) wait_turn(spins);
    }
}

/* The packed float32 buffer's layout (see the top). dloshape.models.packing.PackedLayout defines the
 * same offsets for the writer, and FastTimeSeries refuses a kernel whose offsets differ from it. */
int dlo_panel_width(void) { return PW; }

/* Where the layers' float32 weights end (the head starts), in floats. */
long dlo_head_offset(int L, int K0, int H) {
    long offset = 0;
    for (int l = 0; l < L; l++) {
        const int K = l == 0 ? K0 : 2 * H;
        offset += 2 * panelled(K, 4 * H) + 8 * H + 2 * panelled(H, 4 * H);
    }
    return offset;
}

/* Where the bfloat16 path's extras start (the head ends), in floats. */
long dlo_extras_offset(int L, int K0, int H, int M, int O) {
    return dlo_head_offset(L, K0, H) + panelled(M * 2 * H, O) + O;
}

/* One lane's share of the forward pass over the whole batch: both directions with one lane,
 * direction `lane` with two. */
static void run_lane(const job_t *j, int lane) {
    const int B = j->B, M = j->M, S = j->S, A = j->A, H = j->H, O = j->O, K0 = S + A, BM = B * M;
    float *ya = j->scratch, *yb = ya + (long)BM * 2 * H;
    float *mine = j->scratch + shared_scratch(B, M, H) + lane * lane_scratch(B, M, H, K0);
    mine += (16 - ((unsigned long)mine / sizeof(float)) % 16) % 16;  /* 64-byte aligned */
    const lane_t ll = lane_layout(B, M, H, K0, mine);
    float *pre = ll.pre, *z = ll.z, *h = ll.h, *c = ll.c, *xin = ll.xin;
    const long ld = ll.ld;
    bf16_t q = {j->packed_bf16, ll.a, ll.cblk};
#if DLO_AMX
    if (q.w) amx_configure();
#endif
    const uint16_t *pq = j->packed_bf16;
    for (int b = 0; b < B; b++)  /* the input rows [X_t, U_t] of every sample, gathered */
        for (int t = 0; t < M; t++) {
            float *row = xin + ((long)b * M + t) * K0;
            memcpy(row, j->states + ((long)b * j->MS + t) * S, sizeof(float) * S);
            memcpy(row + S, j->commands + ((long)b * j->MC + t) * A, sizeof(float) * A);
        }
    const float *p = j->packed, *x = xin;
    long ldx = K0;
    const float *bias0 = 0;  /* the bfloat16 path's first-layer bias */
    if (pq) {  /* normalise the inputs in float32 (the extras follow the head: see the top) */
        const float *extras = j->packed + dlo_extras_offset(j->L, K0, H, M, O);
        const float *mean = extras, *inv_std = extras + K0;
        bias0 = extras + 2 * K0;
        for (long r = 0; r < (long)BM; r++)
            for (int k = 0; k < K0; k++) xin[r * K0 + k] = (xin[r * K0 + k] - mean[k]) * inv_std[k];
    }
    float *y = ya;
    for (int l = 0; l < j->L; l++) {
        const int K = l == 0 ? K0 : 2 * H;
        const float *w_ih = p, *bias = l == 0 && bias0 ? bias0 : p + 2 * panelled(K, 4 * H);
        const float *w_hh = p + 2 * panelled(K, 4 * H) + 8 * H;
        p = w_hh + 2 * panelled(H, 4 * H);
        /* the bfloat16 weights: per direction [W_ih; W_hh] packed as one matrix (packing.stacked) */
        const int KX = pad_to(K, 32), ktw = (KX + pad_to(H, 32)) / 32;
        const long cat = dlo_amx_size(KX + pad_to(H, 32), 4 * H);
        const uint16_t *q_cat = pq;
        if (pq) pq += 2 * cat;
        const int P = l == 0 && B > 1 ? j->P : 0;  /* only the first layer's inputs are shared */
        for (int dir = 0; dir < 2; dir++) {
            if (j->lanes == 2 && dir != lane) continue;
            const uint16_t *q_ih = q_cat ? q_cat + dir * cat : 0, *q_hh = q_cat ? q_ih + (KX / 32) * 512 : 0;
#if DLO_AMX
            /* the tiles, with the projections fused into the recurrence, wherever the unfused path
             * below would put every product on the tiles too (so the two agree bit for bit) */
            if (q_cat && B > DP_ROWS && (P == 0 || (B - 1 > DP_ROWS && M > DP_ROWS))) {
                const float *bk = bias + dir * 4 * H;
                if (P > 0) bf16_gemm_into(M, K, 4 * H, x, ldx, q_ih, ktw, bk, 0, pre, ld, q.a);  /* sample 0's steps */
                recurrence_fused(B, M, H, K, dir, P, x, ldx, q_ih, bk, pre, ld, y, z, h, c, q.a);
                continue;
            }
#endif
            /* pre = bias + x @ W_ih: every row, or with a shared prefix sample 0's M rows and the
             * others' rows from step P on, one time step (B - 1 rows, stride M) at a time */
            const int calls = P > 0 ? 1 + M - P : 1;
            for (int k = 0; k < calls; k++) {
                const int rows = P == 0 ? BM : (k == 0 ? M : B - 1);
                const long first = P == 0 || k == 0 ? 0 : M + P + k - 1, step = P == 0 || k == 0 ? 1 : M;
                const float *xk = x + first * ldx, *bk = bias + dir * 4 * H;
                float *pk = pre + first * ld;
#if DLO_BF16
                if (pq) {
                    bf16_gemm_into(rows, K, 4 * H, xk, step * ldx, q_ih, ktw, bk, 0, pk, step * ld, q.a);
                    continue;
                }
#endif
                for (int r = 0; r < rows; r++) memcpy(pk + r * step * ld, bk, sizeof(float) * 4 * H);
                matmul_acc(rows, K, 4 * H, xk, step * ldx, w_ih + dir * panelled(K, 4 * H), 0, &q, pk, step * ld);
            }
            recurrence(B, M, H, dir, P, pre, ld, w_hh + dir * panelled(H, 4 * H),
                       q_hh, ktw, &q, y, z, h, c);
        }
        if (j->lanes == 2) barrier(lane);
        x = y;
        ldx = 2 * H;
        y = (y == ya) ? yb : ya;
    }
    /* the head, split by output panels between the lanes: out = last state + b + y_flat @ W */
    const int KH = M * 2 * H;
    const float *w_head = p, *b_head = p + panelled(KH, O);
    /* (the bfloat16 path splits at a multiple of 32 columns: its tiles come in pairs) */
    const int np = panels(O), split = j->lanes == 2 ? (pq ? 2 * ((np + 3) / 4) : (np + 1) / 2) : np;
    const int p0 = lane == 0 ? 0 : split, p1 = lane == 0 ? split : np;
    const int c0 = p0 * PW, c1 = p1 * PW < O ? p1 * PW : O;
    if (c1 > c0) {
        for (int b = 0; b < B; b++) {
            float *ob = j->out + (long)b * j->LDO;
            const float *last = j->states + ((long)b * j->MS + M - 1) * S;
            for (int q = c0; q < c1; q++) ob[q] = b_head[q] + last[q];
        }
        matmul_acc(B, KH, c1 - c0, x, KH, w_head + (long)p0 * KH * PW,
                   pq ? pq + (long)p0 * (pad_to(KH, 32) / 32) * 512 : 0, &q, j->out + c0, j->LDO);
    }
    if (j->lanes == 2) barrier(lane);
}

/* The second thread: waits for a job (spinning a little, then sleeping), runs lane 1 of it. */
static pthread_mutex_t pool_mu = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t pool_cv = PTHREAD_COND_INITIALIZER;
static pthread_mutex_t call_mu = PTHREAD_MUTEX_INITIALIZER;
static job_t pool_job;
static atomic_int pool_gen, pool_done;
static int pool_started;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#define SPIN_SECONDS 3e-3 /* how long the idle second thread spins before it sleeps: longer than the
                            * Python between two rollouts of an MPC step (~0.7 ms), whose wake-ups
                            * otherwise cost about 1 ms each */

/* arg: pool_gen when the thread was created. Were it read here, a job posted between the creation
 * and the thread's first instruction would count as seen, and its caller would wait forever. */
static void *worker_main(void *arg) {
    int seen = (int)(intptr_t)arg;
    for (;;) {
        const double until = now_s() + SPIN_SECONDS;
        for (int spins = 1; atomic_load_explicit(&pool_gen, memory_order_acquire) == seen; spins++) {
            cpu_relax();
            if ((spins & 63) == 0 && now_s() > until) break;
        }
        if (atomic_load_explicit(&pool_gen, memory_order_acquire) == seen) {
            pthread_mutex_lock(&pool_mu);
            while (atomic_load(&pool_gen) == seen) pthread_cond_wait(&pool_cv, &pool_mu);
            pthread_mutex_unlock(&pool_mu);
        }
        seen = atomic_load(&pool_gen);
        run_lane(&pool_job, 1);
        atomic_store_explicit(&pool_done, seen, memory_order_release);
    }
    return 0;
}

static void after_fork_in_child(void) {  /* the child has no second thread */
    pool_started = 0;
    pthread_mutex_init(&pool_mu, 0);
    pthread_cond_init(&pool_cv, 0);
    pthread_mutex_init(&call_mu, 0);
}

/* Starts the second thread if it is not running; returns 1 when it runs. */
int dlo_start_worker(void) {
    pthread_mutex_lock(&call_mu);
    if (!pool_started) {
        static int atfork_done;
        if (!atfork_done) atfork_done = pthread_atfork(0, 0, after_fork_in_child) == 0;
        pthread_t t;
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        /* (under call_mu, which every job holds while it posts: no job can come between) */
        void *start_gen = (void *)(intptr_t)atomic_load(&pool_gen);
        pool_started = pthread_create(&t, &attr, worker_main, start_gen) == 0;
        pthread_attr_destroy(&attr);
    }
    const int started = pool_started;
    pthread_mutex_unlock(&call_mu);
    return started;
}

/* Runs one job on one lane, or on both (threads >= 2, after dlo_start_worker). */
static void run_job(job_t *j, int threads) {
    if (threads >= 2 && pool_started) {
        j->lanes = 2;
        pool_job = *j;
        const int gen = atomic_fetch_add_explicit(&pool_gen, 1, memory_order_acq_rel) + 1;
        pthread_mutex_lock(&pool_mu);
        pthread_cond_signal(&pool_cv);
        pthread_mutex_unlock(&pool_mu);
        run_lane(j, 0);
        for (unsigned spins = 1; atomic_load_explicit(&pool_done, memory_order_acquire) != gen; spins++) wait_turn(spins);
    } else {
        j->lanes = 1;
        run_lane(j, 0);
    }
}

/* out (B, S) = states[:, M-1] + head(bi-LSTM(states, commands)); packed_bf16: the same weights packed
 * for the tiles (dlo_amx_pack), or null for float32 (always float32 where AMX was not compiled in).
 * states (B, M, S), commands (B, MC, A) with MC >= M (the first M steps are used).
 * threads: 1, or 2 to run the directions on two cores (needs dlo_start_worker() first). */
void dlo_forward(int B, int M, int S, int A, int MC, int H, int L, int O, const float *states,
                 const float *commands, const float *packed, float *out, float *scratch, int threads,
                 const uint16_t *packed_bf16) {
    job_t j = {.B = B, .M = M, .S = S, .A = A, .MC = MC, .H = H, .L = L, .O = O, .lanes = 1, .MS = M, .LDO = O,
               .states = states, .commands = commands, .packed = packed, .out = out, .scratch = scratch,
               .packed_bf16 = DLO_BF16 ? packed_bf16 : 0, .P = 0};
    pthread_mutex_lock(&call_mu);  /* one call at a time: the lanes share the pool */
    run_job(&j, threads);
    pthread_mutex_unlock(&call_mu);
}

/* A rollout of HZ steps, predictions fed back, in one call: traj (B, M + HZ, S) holds the measured
 * states in its first M frames and gets the predictions in the others; commands (B, M - 1 + HZ, A);
 * step i sees frames i .. i + M - 1 and commands i .. i + M - 1 (as models.base.rollout).
 * shared: 1 when every sample has the same measured states and the same first M - 1 commands (an
 * MPC population: only the candidate commands differ); step i's first M - 1 - i time steps are
 * then computed once (see recurrence). */
void dlo_rollout(int B, int M, int HZ, int S, int A, int H, int L, float *traj, const float *commands,
                 const float *packed, float *scratch, int threads, const uint16_t *packed_bf16, int shared) {
    pthread_mutex_lock(&call_mu);
    for (int i = 0; i < HZ; i++) {
        const int P = shared && M - 1 - i > 0 ? M - 1 - i : 0;
        job_t j = {.B = B, .M = M, .S = S, .A = A, .MC = M - 1 + HZ, .H = H, .L = L, .O = S, .lanes = 1,
                   .MS = M + HZ, .LDO = (M + HZ) * S, .states = traj + (long)i * S, .commands = commands + (long)i * A,
                   .packed = packed, .out = traj + (long)(M + i) * S, .scratch = scratch,
                   .packed_bf16 = DLO_BF16 ? packed_bf16 : 0, .P = P};
        run_job(&j, threads);
    }
    pthread_mutex_unlock(&call_mu);
}
