/* The whole forward pass of the time-series bi-LSTM for small batches, in one call.
 *
 * Compiled on first use by dloshape.models.native (gcc/cc -O3 -march=native -ffast-math) and loaded
 * with ctypes. Plain C loops written so the compiler vectorises them: every inner loop runs over a
 * contiguous row of weights, four weight rows at a time, so the accumulators are read and written
 * a quarter as often. Weights come packed in one float32 buffer (packed by FastTimeSeries.refresh):
 * per layer  w_ih forward (K_l, 4H) | w_ih backward (K_l, 4H) | bias (8H, forward first) |
 *            w_hh forward (H, 4H) | w_hh backward (H, 4H),
 * then       w_head (M * 2H, O) | b_head (O); every matrix panelled (below), a bias plain.
 * Gate order is PyTorch's (i, f, g, o). Normalisation is folded into the first projection and the
 * head by the caller.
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

/* Floats one panelled (K, N) matrix takes. */
static inline long panelled(int K, int N) { return (long)panels(N) * K * PW; }

/* One direction of one layer for B samples. pre (B, M, 4H): that direction's input projections
 * plus biases; writes y[b, t, col .. col + H) (y is (B, M, 2H)). z: B x 4H, h and c: B x H scratch.
 * With one sample the h @ W_hh product is a matrix-vector product (eight FMA chains over two
 * panels); with several it is a small matrix product, eight rows at a time. */
static void recurrence(int B, int M, int H, int dir, const float *restrict pre, const float *restrict whh,
                       float *restrict y, float *restrict z, float *restrict h, float *restrict c) {
    const int col = H * dir;
    for (int s = 0; s < M; s++) {
        const int t = dir ? M - 1 - s : s;
        for (int b = 0; b < B; b++)
            memcpy(z + (long)b * 4 * H, pre + ((long)b * M + t) * 4 * H, sizeof(float) * 4 * H);
        if (s > 0) {
            if (B == 1) gemv_acc(H, 4 * H, h, whh, z);
            else proj_acc(B, H, 4 * H, h, H, whh, z, 4 * H);
        }
        for (int b = 0; b < B; b++) {
            float *restrict zb = z + (long)b * 4 * H, *restrict hb = h + (long)b * H, *restrict cb = c + (long)b * H;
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

/* Floats of scratch per lane, and shared, for B samples. */
static inline long lane_scratch(int B, int M, int H, int K0) {
    return (long)B * (M * 4L * H + 6L * H + (long)M * K0);
}
static inline long shared_scratch(int B, int M, int H) { return 2L * B * M * 2 * H; }

/* Scratch floats needed by dlo_forward for up to B samples (enough for two lanes). */
long dlo_scratch_size(int B, int M, int H, int K0) { return shared_scratch(B, M, H) + 2 * lane_scratch(B, M, H, K0); }


typedef struct {
    int B, M, S, A, MC, H, L, O, lanes;
    const float *states, *commands, *packed;
    float *out, *scratch;
} job_t;

/* A barrier for the two lanes (sense-reversing, spinning: phases last microseconds). */
static atomic_int bar_count, bar_sense;
static int lane_sense[2];

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
}

static void barrier(int lane) {
    const int sense = lane_sense[lane] = !lane_sense[lane];
    if (atomic_fetch_add_explicit(&bar_count, 1, memory_order_acq_rel) == 1) {
        atomic_store_explicit(&bar_count, 0, memory_order_relaxed);
        atomic_store_explicit(&bar_sense, sense, memory_order_release);
    } else {
        while (atomic_load_explicit(&bar_sense, memory_order_acquire) != sense) cpu_relax();
    }
}

/* One lane's share of the forward pass over the whole batch: both directions with one lane,
 * direction `lane` with two. */
static void run_lane(const job_t *j, int lane) {
    const int B = j->B, M = j->M, S = j->S, A = j->A, H = j->H, O = j->O, K0 = S + A, BM = B * M;
    float *ya = j->scratch, *yb = ya + (long)BM * 2 * H;
    float *mine = j->scratch + shared_scratch(B, M, H) + lane * lane_scratch(B, M, H, K0);
    float *pre = mine, *z = pre + (long)BM * 4 * H, *h = z + (long)B * 4 * H, *c = h + (long)B * H;
    float *xin = c + (long)B * H;
    for (int b = 0; b < B; b++)  /* the input rows [X_t, U_t] of every sample, gathered */
        for (int t = 0; t < M; t++) {
            float *row = xin + ((long)b * M + t) * K0;
            memcpy(row, j->states + ((long)b * M + t) * S, sizeof(float) * S);
            memcpy(row + S, j->commands + ((long)b * j->MC + t) * A, sizeof(float) * A);
        }
    const float *p = j->packed, *x = xin;
    long ldx = K0;
    float *y = ya;
    for (int l = 0; l < j->L; l++) {
        const int K = l == 0 ? K0 : 2 * H;
        const float *w_ih = p, *bias = p + 2 * panelled(K, 4 * H);
        const float *w_hh = bias + 8 * H;
        p = w_hh + 2 * panelled(H, 4 * H);
        for (int dir = 0; dir < 2; dir++) {
            if (j->lanes == 2 && dir != lane) continue;
            for (int r = 0; r < BM; r++) memcpy(pre + (long)r * 4 * H, bias + dir * 4 * H, sizeof(float) * 4 * H);
            proj_acc(BM, K, 4 * H, x, ldx, w_ih + dir * panelled(K, 4 * H), pre, 4 * H);
            recurrence(B, M, H, dir, pre, w_hh + dir * panelled(H, 4 * H), y, z, h, c);
        }
        if (j->lanes == 2) barrier(lane);
        x = y;
        ldx = 2 * H;
        y = (y == ya) ? yb : ya;
    }
    /* the head, split by output panels between the lanes: out = last state + b + y_flat @ W */
    const int KH = M * 2 * H;
    const float *w_head = p, *b_head = p + panelled(KH, O);
    const int np = panels(O), split = j->lanes == 2 ? (np + 1) / 2 : np;
    const int p0 = lane == 0 ? 0 : split, p1 = lane == 0 ? split : np;
    const int c0 = p0 * PW, c1 = p1 * PW < O ? p1 * PW : O;
    if (c1 > c0) {
        for (int b = 0; b < B; b++) {
            float *ob = j->out + (long)b * O;
            const float *last = j->states + ((long)b * M + M - 1) * S;
            for (int q = c0; q < c1; q++) ob[q] = b_head[q] + last[q];
        }
        if (B == 1) gemv_acc(KH, c1 - c0, x, w_head + (long)p0 * KH * PW, j->out + c0);
        else proj_acc(B, KH, c1 - c0, x, KH, w_head + (long)p0 * KH * PW, j->out + c0, O);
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

#define SPIN_SECONDS 2e-4 /* how long the idle second thread spins before it sleeps */

static void *worker_main(void *arg) {
    (void)arg;
    int seen = atomic_load(&pool_gen);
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
        pool_started = pthread_create(&t, &attr, worker_main, 0) == 0;
        pthread_attr_destroy(&attr);
    }
    const int started = pool_started;
    pthread_mutex_unlock(&call_mu);
    return started;
}

/* out (B, S) = states[:, M-1] + head(bi-LSTM(states, commands)).
 * states (B, M, S), commands (B, MC, A) with MC >= M (the first M steps are used).
 * threads: 1, or 2 to run the directions on two cores (needs dlo_start_worker() first). */
void dlo_forward(int B, int M, int S, int A, int MC, int H, int L, int O, const float *states,
                 const float *commands, const float *packed, float *out, float *scratch, int threads) {
    job_t j = {B, M, S, A, MC, H, L, O, 1, states, commands, packed, out, scratch};
    pthread_mutex_lock(&call_mu);  /* one call at a time: the lanes share the pool */
    if (threads >= 2 && pool_started) {
        j.lanes = 2;
        pool_job = j;
        const int gen = atomic_fetch_add_explicit(&pool_gen, 1, memory_order_acq_rel) + 1;
        pthread_mutex_lock(&pool_mu);
        pthread_cond_signal(&pool_cv);
        pthread_mutex_unlock(&pool_mu);
        run_lane(&j, 0);
        while (atomic_load_explicit(&pool_done, memory_order_acquire) != gen) cpu_relax();
    } else {
        run_lane(&j, 0);
    }
    pthread_mutex_unlock(&call_mu);
}
