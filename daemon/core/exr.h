/* OpenEXR output through the OpenEXRCore C API.
 *
 * Writes every layer of a struct image as scanline channels with standard
 * names (R G B A, diffuse.R ..., N.X ..., Z) that exrheader, OpenImageIO and
 * Nuke read. Render settings travel as header attributes. */
#ifndef BRDFD_CORE_EXR_H
#define BRDFD_CORE_EXR_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "image.h"

enum exr_out_pixel {
        EXR_OUT_HALF,
        EXR_OUT_FLOAT,
};

enum exr_out_compression {
        EXR_OUT_COMPRESSION_NONE,
        EXR_OUT_COMPRESSION_RLE,
        EXR_OUT_COMPRESSION_ZIPS,
        EXR_OUT_COMPRESSION_ZIP,
        EXR_OUT_COMPRESSION_PIZ,
        EXR_OUT_COMPRESSION_PXR24,
        EXR_OUT_COMPRESSION_B44,
        EXR_OUT_COMPRESSION_B44A,
        EXR_OUT_COMPRESSION_DWAA, /* refused (-ENOTSUP): OpenEXRCore 3.1 cannot encode DWA */
        EXR_OUT_COMPRESSION_DWAB, /* refused (-ENOTSUP) */
        EXR_OUT_COMPRESSION_COUNT,
};

enum exr_header_attr_kind {
        EXR_HDR_STRING,
        EXR_HDR_INT,
        EXR_HDR_DOUBLE,
};

/* One extra header attribute, e.g. {"brdfd.model", EXR_HDR_STRING,
 * .s = "blinn_phong"}. Names must be non-empty, at most
 * EXR_ATTR_NAME_MAX bytes and not one of the required EXR attributes. */
#define EXR_ATTR_NAME_MAX 255
#define EXR_MAX_ATTRS 64

struct exr_header_attr {
        const char *name;
        enum exr_header_attr_kind kind;
        const char *s;
        int32_t i;
        double d;
};

/* Who deflates ZIP/ZIPS chunks. Both write the same zlib stream format
 * (any zlib inflater, OpenEXR's included, reads either) and the same
 * pixels; the bytes of the stream differ. */
enum exr_deflate_impl {
        /* the default: EXR_DEFLATE_RUNS for half output, EXR_DEFLATE_ISAL
         * for float output (where ours writes 33 % larger files on the
         * benchmark image); level 0 only (docs/render.md "Encoding,
         * seventh round") */
        EXR_DEFLATE_AUTO,
        EXR_DEFLATE_ISAL,       /* our compress_fn, Intel ISA-L (igzip) at EXR_ISAL_LEVEL */
        EXR_DEFLATE_LIBDEFLATE, /* our compress_fn, libdeflate at EXR_DEFLATE_LEVEL: for comparison */
        EXR_DEFLATE_ZLIB,       /* OpenEXRCore's own (zlib compress2 at EXR_ZIP_LEVEL): for comparison */
        /* our compress_fn, ISA-L's one-pass level 0 with one Huffman table
         * per encode built from a sample of the image (exr.c sample_table;
         * level must be 0): about 12 % less CPU than level 1, 2-20 % more
         * bytes (docs/render.md "Encoding, fourth round"); chunks of less
         * than 32 KiB packed (ZIPS, narrow images) at ISA-L level 1 */
        EXR_DEFLATE_ISAL_SAMPLED,
        /* our compress_fn, our own deflate (exr_deflate.c): runs and
         * repeats of the channel line before and the row above (and, for
         * float, of the value before), at least 16 bytes, and in blocks
         * with many short periodic repeats matches of 4 bytes and more at
         * distances 2-4; one dynamic Huffman table per byte plane; about
         * 0.6x ISA-L level 1's CPU at half/zip on the benchmark image;
         * 11 % smaller there, 9 % on the demo and liver scenes, 4.5 %
         * larger on brdfd-bench's smooth grey sphere, up to 10 %
         * larger on a small image with every layer, 13 % (grey) and
         * 28 % (coloured) larger on noise-free analytic spheres (repeats
         * of the row above, shifted, that it does not look for); level
         * must be 0 (docs/render.md "Encoding, sixth round", "seventh
         * round"). ISA-L stays selectable (EXR_DEFLATE_ISAL, "isa-l"). */
        EXR_DEFLATE_RUNS,
};

/* "auto", "isa-l", "libdeflate", "zlib", "isa-l-sampled", "runs" ("unknown" otherwise). */
const char *exr_deflate_name(enum exr_deflate_impl d);

struct exr_write_options {
        enum exr_out_pixel pixel;             /* half or float for every channel */
        enum exr_out_compression compression;
        const struct exr_header_attr *attrs;  /* optional */
        size_t attr_count;
        /* Compressed chunks are encoded by this many threads (0: online
         * CPUs, at most EXR_MAX_THREADS); the bytes of the file do not
         * depend on it. Uncompressed output is written by the caller's
         * thread (a transposition and a copy per scanline). The ZIP/ZIPS
         * compressors (ISA-L, libdeflate or our deflate's state and
         * scratch) are kept between encodes, at most 8 in the process,
         * about 20.6 MB at most (exr.c, docs/render.md "Encoder memory
         * and page faults"). */
        unsigned threads;
        enum exr_deflate_impl deflate; /* ZIP/ZIPS only; default EXR_DEFLATE_AUTO */
        /* ZIP/ZIPS deflate level: 0 = the default of the implementation
         * (EXR_ISAL_LEVEL, EXR_DEFLATE_LEVEL, EXR_ZIP_LEVEL); ISA-L 1..3,
         * libdeflate 1..12, zlib 1..9 (auto, isa-l-sampled, runs: 0 only). */
        int level;
        /* Optional out (not NULL): on success, with half output, the
         * channel values written as +-65504 because they lie beyond it
         * (finite, |v| > 65504: what exr_half_clamped_count counts),
         * counted by the packer as it converts; 0 for float output. */
        uint64_t *half_clamped;
};

#define EXR_MAX_THREADS 64
/* zlib level of ZIP and ZIPS output through EXR_DEFLATE_ZLIB (exr.c says
 * why not zlib's default 6). */
#define EXR_ZIP_LEVEL 4
/* libdeflate level of ZIP and ZIPS output through EXR_DEFLATE_LIBDEFLATE (the default until ISA-L;
 * docs/render.md "Encoding" has the measured trade). */
#define EXR_DEFLATE_LEVEL 2
/* ISA-L level of ZIP and ZIPS output through EXR_DEFLATE_ISAL (the default's for float output). */
#ifndef EXR_ISAL_LEVEL
#define EXR_ISAL_LEVEL 1
#endif

/* Defaults: float, ZIP, no attributes, all online CPUs. */
void exr_write_options_default(struct exr_write_options *opts);

const char *exr_out_compression_name(enum exr_out_compression c);
/* Channel values (every channel of every layer of img) that half output
 * writes as +-65504 because they lie beyond it: the daemon reports the
 * count (RenderReport.half_clamped_values) so a clamp is never silent. */
uint64_t exr_half_clamped_count(const struct image *img);

/* Whether exr_encode can write c with this OpenEXRCore (3.1 has no DWA
 * encoder): HelloReply.compressions lists only these, and a request for
 * another is refused before it is queued. */
bool exr_out_compression_supported(enum exr_out_compression c);
/* "zip" -> EXR_OUT_COMPRESSION_ZIP; -EINVAL for an unknown name. */
int exr_out_compression_from_name(const char *name, enum exr_out_compression *ret);

/* Encodes img to a malloc'd buffer (*ret_buf, freed by the caller). */
int exr_encode(const struct image *img, const struct exr_write_options *opts,
               void **ret_buf, size_t *ret_len, struct core_error *err);
/* The encoded file of exr_encode_buffer: data[0..len), given back with
 * exr_buffer_release (not free). */
struct exr_buffer {
        void *data;
        size_t len;
        size_t cap; /* > 0: a kept huge-page buffer of that capacity (hugebuf.h); 0: malloc'd */
};
/* As exr_encode, into a buffer that exr_buffer_release keeps for the next
 * file of the same size (an output of 2 MiB and more reserved: hugebuf.h,
 * at most HUGEBUF_CACHE_BYTES kept with the image layers; docs/render.md
 * "Kept buffers"); the same bytes as exr_encode. What the daemon uses. */
int exr_encode_buffer(const struct image *img, const struct exr_write_options *opts, struct exr_buffer *out,
                      struct core_error *err);
/* The most bytes an encode of img with opts can take (pixels as stored
 * uncompressed, chunk headers, offset table, header room); 0 on overflow. */
size_t exr_encode_bound(const struct image *img, const struct exr_write_options *opts);
/* As exr_encode, into the caller's buf of cap bytes (a mapping shared with
 * a client: the daemon's shared images), never grown or freed: the same
 * bytes as exr_encode, their count in *ret_len. -ENOSPC (buf untouched)
 * when cap < exr_encode_bound, or when a compressed file outgrows it. */
int exr_encode_into(const struct image *img, const struct exr_write_options *opts, void *buf, size_t cap,
                    size_t *ret_len, struct core_error *err);
/* Gives b's buffer back (kept or freed) and empties b. NULL is ignored. */
void exr_buffer_release(struct exr_buffer *b);
/* Encodes img and writes all of it to fd (handles short writes, EINTR). */
int exr_write_fd(const struct image *img, const struct exr_write_options *opts,
                 int fd, struct core_error *err);
/* Writes to a temporary file in path's directory, fsyncs it, renames it
 * over path and fsyncs the directory: readers see the old file or the
 * complete new one, never a partial file. */
int exr_write_path_atomic(const struct image *img, const struct exr_write_options *opts,
                          const char *path, struct core_error *err);

/* float -> half bits as OpenEXR converts them (Imath's
 * imath_float_to_half: round to nearest even, denormals kept), with F16C
 * where the CPU has it; exposed for the tests. */
void exr_floats_to_half(const float *src, uint16_t *dst, size_t n);

#endif
