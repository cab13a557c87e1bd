/* Portable stand-ins for the AVX-512 and AVX512-BF16 intrinsics the kernel's AVX512-BF16 path uses,
 * lane by lane in plain C, so that its logic (packing, indexing, masks, row blocks) runs and is
 * tested on a CPU without those instructions: tests/models/test_fast.py builds _fastlstm.c with
 * -DDLO_EMULATE_BF16='"<this file>"'. Not for speed; the real instructions are tested where the
 * CPU has them. VDPBF16PS is modelled as Intel documents it: each pair of bfloat16 products added
 * to the float32 lane, odd element first. */
#include <stdint.h>
#include <string.h>

typedef float __m512 __attribute__((vector_size(64)));
typedef int32_t __m512i __attribute__((vector_size(64)));
typedef uint16_t __m512bh __attribute__((vector_size(64)));
typedef uint16_t __mmask16;

static inline float emu_from_bf16(uint16_t h) {
    union { uint32_t u; float f; } x = {(uint32_t)h << 16};
    return x.f;
}

static inline uint16_t emu_to_bf16(float v) {  /* round to nearest even, as VCVTNE2PS2BF16 */
    union { float f; uint32_t u; } x = {v};
    return (uint16_t)((x.u + 0x7fffu + ((x.u >> 16) & 1u)) >> 16);
}

static inline __m512 _mm512_setzero_ps(void) { return (__m512){0}; }
static inline __m512 _mm512_set1_ps(float v) { __m512 r; for (int i = 0; i < 16; i++) r[i] = v; return r; }
static inline __m512i _mm512_set1_epi32(int v) { __m512i r; for (int i = 0; i < 16; i++) r[i] = v; return r; }
static inline __m512 _mm512_add_ps(__m512 a, __m512 b) { return a + b; }
static inline __m512 _mm512_sub_ps(__m512 a, __m512 b) { return a - b; }
static inline __m512 _mm512_mul_ps(__m512 a, __m512 b) { return a * b; }
static inline __m512 _mm512_fmadd_ps(__m512 a, __m512 b, __m512 c) { return a * b + c; }
static inline __m512 _mm512_fnmadd_ps(__m512 a, __m512 b, __m512 c) { return c - a * b; }
static inline __m512 _mm512_min_ps(__m512 a, __m512 b) { __m512 r; for (int i = 0; i < 16; i++) r[i] = a[i] < b[i] ? a[i] : b[i]; return r; }
static inline __m512 _mm512_max_ps(__m512 a, __m512 b) { __m512 r; for (int i = 0; i < 16; i++) r[i] = a[i] > b[i] ? a[i] : b[i]; return r; }
static inline __m512 _mm512_rcp14_ps(__m512 a) { __m512 r; for (int i = 0; i < 16; i++) r[i] = 1.0f / a[i]; return r; }

static inline __m512i _mm512_loadu_si512(const void *p) { __m512i r; memcpy(&r, p, 64); return r; }
static inline void _mm512_storeu_si512(void *p, __m512i v) { memcpy(p, &v, 64); }

/* masked lanes are neither read nor written (the kernel relies on it at the ends of rows) */
static inline __m512 _mm512_maskz_loadu_ps(__mmask16 m, const float *p) {
    __m512 r = {0};
    for (int i = 0; i < 16; i++) if (m >> i & 1) r[i] = p[i];
    return r;
}
static inline void _mm512_mask_storeu_ps(float *p, __mmask16 m, __m512 v) {
    for (int i = 0; i < 16; i++) if (m >> i & 1) p[i] = v[i];
}

/* lanes 0..15 from b, 16..31 from a */
static inline __m512bh _mm512_cvtne2ps_pbh(__m512 a, __m512 b) {
    __m512bh r;
    for (int i = 0; i < 16; i++) r[i] = emu_to_bf16(b[i]), r[16 + i] = emu_to_bf16(a[i]);
    return r;
}

static inline __m512 _mm512_dpbf16_ps(__m512 src, __m512bh a, __m512bh b) {
    for (int i = 0; i < 16; i++) {
        src[i] += emu_from_bf16(a[2 * i + 1]) * emu_from_bf16(b[2 * i + 1]);
        src[i] += emu_from_bf16(a[2 * i]) * emu_from_bf16(b[2 * i]);
    }
    return src;
}
