/* sample.h: the face kernels' bilinear RGBA sample from an image in the local store (raster.cl, hair.cl).
 * (xf, yf) are texel coordinates already clamped or tested to [0, w - 1] x [0, h - 1] (texel centres at
 * integers); the arithmetic is the numpy references' (apps/face/makeup.py, apps/face/hair.py), in the same
 * order, so a kernel that includes this after `#pragma OPENCL FP_CONTRACT OFF` gives the same values. */
#ifndef CELLSIM_SAMPLE_H
#define CELLSIM_SAMPLE_H

inline __attribute__((always_inline)) float4 bilinear_rgba(__local const uchar4 *img, int w, int h, float xf, float yf) {
    const int xi = min((int)xf, w - 2), yi = min((int)yf, h - 2);
    const float ox = xf - (float)xi, oy = yf - (float)yi;
    const float4 c00 = convert_float4(img[yi * w + xi]), c01 = convert_float4(img[yi * w + xi + 1]);
    const float4 c10 = convert_float4(img[(yi + 1) * w + xi]), c11 = convert_float4(img[(yi + 1) * w + xi + 1]);
    return (c00 * (1.0f - ox) + c01 * ox) * (1.0f - oy) + (c10 * (1.0f - ox) + c11 * ox) * oy;
}

#endif
