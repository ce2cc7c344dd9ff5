// mesh.frag — every shading variant of the asset and of the ground receiver, selected by #defines.
//
// References: Blinn 1977 (Blinn-Phong), Mikkelsen 2008 (MikkTSpace decode), Williams 1978 and
// Reeves et al. 1987 (shadow maps, percentage-closer filtering), Holbert 2011 (normal-offset
// shadows), Welsh 2004 (offset mapping with offset limiting), McGuire & McGuire 2005 (steep
// parallax), Tatarchuk 2006 (parallax occlusion mapping and its soft self-shadowing).
#include "common.glsl"

in vec3 v_position;
in vec3 v_normal;
in vec2 v_uv;
in vec4 v_tangent;
#if SHADING_MODEL == SHADING_GOURAUD
in vec3 v_ambient;
in vec3 v_direct[MAX_LIGHTS];
#endif
#if HAS_VERTEX_COLOR
in vec3 v_color;
#endif

uniform vec2 u_object_id;       // (asset, ground) coverage written to attachment 1
uniform float u_reflectivity;   // mix towards the environment

layout(location = 0) out vec4 o_color;   // linear RGB, alpha 1
layout(location = 1) out vec2 o_id;      // (asset coverage, ground coverage)
layout(location = 2) out vec4 o_normal;  // world shading normal (xyz) and light 0's shadow-map
                                          // visibility (w; 1 for constant shading), read back on request

// Deferred shading of dense meshes without maps (the hi-poly reference): DEFERRED_PASS 1 writes
// the surface (render-space position, shading normal, coverage, and with colour data its albedo
// and occlusion) per pixel, 2 lights those pixels with the same code as the forward pass (0): a
// 532k-triangle mesh covering 512² pixels is then shaded once per pixel instead of once per tiny
// triangle's fragment quad.
#if DEFERRED_PASS == 2
uniform sampler2D u_gbuf_position;
uniform sampler2D u_gbuf_id;
uniform sampler2D u_gbuf_normal;
uniform int u_gbuf_object;               // 0: light the asset's pixels, 1: the ground's
#endif

#if HAS_NORMAL_MAP
uniform sampler2D u_normal_map;          // encoded n * 0.5 + 0.5, raw
#endif

// Albedo and occlusion (validator/scene.py Material / RenderMesh): the base-colour texels are
// LINEAR floats (decoded from sRGB once, on the CPU, before upload and filtering), so they are
// used as sampled; vertex colours are linear too. Either replaces u_diffuse (both: their product,
// as glTF multiplies COLOR_0 by the base-colour texture). The occlusion map scales the ambient and
// environment terms only: direct light is shadowed by the shadow maps, not by baked occlusion.
#if HAS_BASE_COLOR_MAP
uniform sampler2D u_base_color_map;      // linear RGB albedo
#endif
#if HAS_OCCLUSION_MAP
uniform sampler2D u_occlusion_map;       // unoccluded fraction in [0, 1]
#endif
#define COLOUR_DATA (HAS_BASE_COLOR_MAP || HAS_OCCLUSION_MAP || HAS_VERTEX_COLOR)
#if DEFERRED_PASS == 1 && COLOUR_DATA
layout(location = 3) out vec4 o_albedo;  // albedo (rgb) and occlusion (a) for the lighting pass
#endif
#if DEFERRED_PASS == 2 && COLOUR_DATA
uniform sampler2D u_gbuf_albedo;
#endif
#if HAS_BASE_COLOR_MAP || HAS_VERTEX_COLOR
#define ALBEDO albedo
#else
#define ALBEDO u_diffuse
#endif

#if PARALLAX_MODE > 0
uniform sampler2D u_height_map;          // normalised t in [0, 1]
uniform float u_height_scale;            // displacement = t * scale + bias, object units
uniform float u_height_bias;
uniform int u_parallax_layers;
// The eye / light ray's tangent-space z is clamped to this (about 88.9 degrees from the normal)
// so a ray along the surface cannot push the march across the whole atlas. It was 0.1 (84 deg):
// at the validator's 5-degree grazing view that shortened every offset by 13 %, 60 texels of
// "swimming" on the brick wall's 0.11-unit height range.
const float PARALLAX_MIN_COS = 0.02;
// Grazing rays travel far across the map, so they get more layers (Tatarchuk 2006 varies the
// count with the view angle): u_parallax_layers per height range of sideways travel, that is
// u_parallax_layers * ceil(tan(view angle)), at most PARALLAX_MAX_LAYERS.
const int PARALLAX_MAX_LAYERS = 1024;
// Self-shadow: an occluder this fraction of the height range above the light ray is full shadow.
const float PARALLAX_SHADOW_SOFTNESS = 0.05;
#endif

#if HAS_REFLECTION
uniform samplerCube u_environment;       // OpenGL face order, linear RGB
uniform float u_env_lod;                 // mip level chosen on the CPU from the shininess
#endif

#if HAS_SHADOWS
uniform mat4 u_shadow_matrix[SHADOW_MAP_COUNT];   // render space -> [0, 1]^3 shadow-map coordinates
uniform vec2 u_shadow_params[SHADOW_MAP_COUNT];   // x: texel size in map uv, y: normal offset (units)
uniform int u_light_shadow_slot[MAX_LIGHTS];      // shadow slot of each light, -1 = none
uniform sampler2DShadow u_shadow_map0;
#if SHADOW_MAP_COUNT > 1
uniform sampler2DShadow u_shadow_map1;
#endif
#if SHADOW_MAP_COUNT > 2
uniform sampler2DShadow u_shadow_map2;
#endif
#if SHADOW_MAP_COUNT > 3
uniform sampler2DShadow u_shadow_map3;
#endif

// One bilinear depth-compare tap (GLSL 330 cannot index a sampler array with a variable).
float shadowTap(int slot, vec3 c) {
#if SHADOW_MAP_COUNT > 1
    if (slot == 1) return textureLod(u_shadow_map1, c, 0.0);
#endif
#if SHADOW_MAP_COUNT > 2
    if (slot == 2) return textureLod(u_shadow_map2, c, 0.0);
#endif
#if SHADOW_MAP_COUNT > 3
    if (slot == 3) return textureLod(u_shadow_map3, c, 0.0);
#endif
    return textureLod(u_shadow_map0, c, 0.0);
}

// Fraction of PCF_KERNEL^2 taps that see the light; the receiver is pushed along its geometric
// normal (normal-offset bias, scaled by sin of the angle to the light). Outside the map = lit.
float shadowVisibility(int slot, vec3 p, vec3 ng, vec3 l) {
    float ndl = clamp(dot(ng, l), 0.0, 1.0);
    float sin_t = sqrt(max(1.0 - ndl * ndl, 0.0));
    vec3 c = (u_shadow_matrix[slot] * vec4(p + ng * (u_shadow_params[slot].y * sin_t), 1.0)).xyz;
    if (any(lessThan(c.xy, vec2(0.0))) || any(greaterThan(c.xy, vec2(1.0)))) return 1.0;
    c.z = min(c.z, 1.0);
    const int R = PCF_KERNEL / 2;
    float sum = 0.0;
    for (int j = -R; j <= R; ++j)
        for (int i = -R; i <= R; ++i)
            sum += shadowTap(slot, vec3(c.xy + vec2(i, j) * u_shadow_params[slot].x, c.z));
    return sum / float(PCF_KERNEL * PCF_KERNEL);
}
#endif

// ---- per-pixel frame, shared by the parallax helpers (file-scope, set in main)
vec3 g_T;              // normalised tangent-space axes (world orientation)
vec3 g_B;
vec3 g_N;
vec2 g_uv_per_unit;    // uv change per object unit along T and B (from screen derivatives)
vec2 g_duvdx;          // uv derivatives of the rasterised point (for textureGrad in loops)
vec2 g_duvdy;
float g_view_slope;    // sideways travel of the eye ray per unit of height (tan of its angle, clamped)
vec2 g_hgrad;          // the shorter of g_duvdx, g_duvdy in height-map texels (see heightAt)

#if PARALLAX_MODE > 0
// The march reads heights at the mip level of the pixel footprint's SHORT axis. The usual choice
// (the long axis) blurs the relief at grazing views, and a height error is multiplied by
// cot(view angle) in the offset: brick_wall at 5 degrees swam p90 70 texels that way, 1.4 with
// this (hardware anisotropic filtering: 8.5, and llvmpipe's stippled the self-shadows). The long
// axis then aliases a little, which the layer march averages anyway.
float heightAt(vec2 uv) {
    return textureGrad(u_height_map, uv, g_hgrad, g_hgrad).r * u_height_scale + u_height_bias;
}
float heightMax() { return max(u_height_bias, u_height_bias + u_height_scale); }
float heightMin() { return min(u_height_bias, u_height_bias + u_height_scale); }

// uv of the height-field point seen along the eye ray through uv0; z_hit = its height.
// dir = uv change per unit of height along the ray (tangent-space eye vector / its z).
vec2 parallaxUV(vec2 uv0, vec2 dir, out float z_hit) {
#if PARALLAX_MODE == 1
    // Offset mapping with offset limiting (Welsh 2004): one lookup, offset h * V.xy.
    float h = heightAt(uv0);
    z_hit = h;
    return uv0 + h * dir;
#else
    // March from the top of the height range down in equal steps (layers, above) until the ray
    // is below the height field (steep parallax), then (POM) intersect the last segment linearly.
    float hmax = heightMax();
    float range = hmax - heightMin();
    int layers = min(u_parallax_layers * max(1, int(ceil(g_view_slope))), max(u_parallax_layers, PARALLAX_MAX_LAYERS));
    float layer = range / float(layers);
    float z = hmax;
    vec2 uv = uv0 + z * dir;
    float h = heightAt(uv);
    float z_prev = z;
    float h_prev = h;
    for (int i = 1; i <= layers && h < z; ++i) {
        z_prev = z;
        h_prev = h;
        z = hmax - float(i) * layer;
        uv = uv0 + z * dir;
        h = heightAt(uv);
    }
#if PARALLAX_MODE == 3
    float above = z_prev - h_prev;   // > 0 before the crossing
    float below = h - z;             // >= 0 after it
    float w = above + below > 0.0 ? above / (above + below) : 0.0;
    z = mix(z_prev, z, w);
    uv = uv0 + z * dir;
#endif
    z_hit = z;
    return uv;
#endif
}

#if PARALLAX_SELF_SHADOW
// Soft self-shadow of the height field towards light l (Tatarchuk 2006): march from the hit up to
// the top of the range; the highest weighted occluder above the light ray sets the shadow.
float parallaxSelfShadow(vec3 l, vec2 uv_hit, float z_hit) {
    vec3 lts = vec3(dot(l, g_T), dot(l, g_B), dot(l, g_N));
    if (lts.z <= 0.0) return 0.0;
    float hmax = heightMax();
    float range = hmax - heightMin();
    float layer = range / float(u_parallax_layers);
    // start half a layer above the hit: the march found it to within a layer (steep) or less (POM)
    float z0 = z_hit + 0.5 * layer;
    float span = hmax - z0;
    if (span <= 0.0 || range <= 0.0) return 1.0;
    vec2 ldir = lts.xy / max(lts.z, PARALLAX_MIN_COS) * g_uv_per_unit;
    float dz = span / float(u_parallax_layers);
    float occl = 0.0;
    for (int k = 1; k <= u_parallax_layers; ++k) {
        float z = z0 + float(k) * dz;
        float h = heightAt(uv_hit + (z - z_hit) * ldir);
        occl = max(occl, (h - z) * (1.0 - float(k) / float(u_parallax_layers + 1)));
    }
    return 1.0 - clamp(occl / (PARALLAX_SHADOW_SOFTNESS * range), 0.0, 1.0);
}
#endif
#endif

void main() {
#if DEFERRED_PASS == 2
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 gid = texelFetch(u_gbuf_id, px, 0).xy;
    if ((u_gbuf_object == 0 ? gid.x : gid.y) < 0.5) discard;
    vec3 p = texelFetch(u_gbuf_position, px, 0).xyz;
    vec3 n = texelFetch(u_gbuf_normal, px, 0).xyz;
    vec3 ng = n;  // no normal map in a deferred variant: the shading normal is the geometric one
    vec3 v = safeNormalize(u_camera_pos - p, vec3(0.0, 0.0, 1.0));
#else
    vec3 p = v_position;
    vec3 v = safeNormalize(u_camera_pos - p, vec3(0.0, 0.0, 1.0));
    // Screen derivatives first, in uniform control flow.
    vec3 dpdx = dFdx(p);
    vec3 dpdy = dFdy(p);
    g_duvdx = dFdx(v_uv);
    g_duvdy = dFdy(v_uv);
#if PARALLAX_MODE > 0
    vec2 hsize = vec2(textureSize(u_height_map, 0));
    g_hgrad = length(g_duvdx * hsize) < length(g_duvdy * hsize) ? g_duvdx : g_duvdy;
#endif

    // Geometric normal: the face normal for flat shading, else the interpolated vertex normal.
#if SHADING_MODEL == SHADING_FLAT
    vec3 ng = safeNormalize(cross(dpdx, dpdy), v);
    if (dot(ng, v) < 0.0) ng = -ng;
#else
    vec3 ng = safeNormalize(v_normal, v);
#endif

    // MikkTSpace frame from the UNNORMALISED interpolated N and T, bitangent sign * cross(N, T).
    vec3 N = v_normal;
    vec3 T = v_tangent.xyz;
    vec3 B = v_tangent.w * cross(N, T);
    g_N = ng;
    g_T = safeNormalize(T, vec3(1.0, 0.0, 0.0));
    g_B = safeNormalize(B, cross(g_N, g_T));

    // Object units per uv unit along u and v: [dP/du dP/dv] = [dpdx dpdy] * inverse([duvdx duvdy]),
    // exact per triangle (P is affine in uv on a triangle's plane).
    float det = g_duvdx.x * g_duvdy.y - g_duvdx.y * g_duvdy.x;
    vec3 dpdu = (dpdx * g_duvdy.y - dpdy * g_duvdx.y);
    vec3 dpdv = (dpdy * g_duvdx.x - dpdx * g_duvdy.x);
    float lu = length(dpdu);
    float lv = length(dpdv);
    g_uv_per_unit = (abs(det) > 0.0 && lu > 0.0 && lv > 0.0) ? vec2(abs(det) / lu, abs(det) / lv) : vec2(0.0);

    vec2 uv = v_uv;
    float z_hit = 0.0;
#if PARALLAX_MODE > 0
    vec3 vts = vec3(dot(v, g_T), dot(v, g_B), dot(v, g_N));
#if PARALLAX_MODE == 1
    vec2 dir = vts.xy * g_uv_per_unit;
#else
    vec2 dir = vts.xy / max(vts.z, PARALLAX_MIN_COS) * g_uv_per_unit;
    g_view_slope = length(vts.xy) / max(vts.z, PARALLAX_MIN_COS);
#endif
    uv = parallaxUV(v_uv, dir, z_hit);
#endif

    // Shading normal.
    vec3 n = ng;
#if HAS_NORMAL_MAP
    vec3 t = textureGrad(u_normal_map, uv, g_duvdx, g_duvdy).rgb * 2.0 - 1.0;
#if NORMAL_MAP_OBJECT_SPACE
    n = safeNormalize(u_normal_matrix * t, ng);
#else
    n = safeNormalize(t.x * T + t.y * B + t.z * N, ng);
#endif
#endif
#endif  // DEFERRED_PASS == 2

    // Albedo and occlusion (see above); the lighting pass reads what the surface pass sampled.
#if HAS_BASE_COLOR_MAP || HAS_VERTEX_COLOR
    vec3 albedo = vec3(1.0);
#endif
#if HAS_OCCLUSION_MAP
    float occlusion = 1.0;
#endif
#if DEFERRED_PASS == 2
#if COLOUR_DATA
    vec4 surface = texelFetch(u_gbuf_albedo, px, 0);
#if HAS_BASE_COLOR_MAP || HAS_VERTEX_COLOR
    albedo = surface.rgb;
#endif
#if HAS_OCCLUSION_MAP
    occlusion = surface.a;
#endif
#endif
#else
#if HAS_VERTEX_COLOR
    albedo = v_color;
#endif
#if HAS_BASE_COLOR_MAP
    albedo *= textureGrad(u_base_color_map, uv, g_duvdx, g_duvdy).rgb;
#endif
#if HAS_OCCLUSION_MAP
    occlusion = textureGrad(u_occlusion_map, uv, g_duvdx, g_duvdy).r;
#endif
#endif

#if DEFERRED_PASS == 1
    o_color = vec4(p, 1.0);
    o_id = u_object_id;
    o_normal = vec4(n, 1.0);
#if COLOUR_DATA
#if HAS_OCCLUSION_MAP
    o_albedo = vec4(ALBEDO, occlusion);
#else
    o_albedo = vec4(ALBEDO, 1.0);
#endif
#endif
#else

    // Lighting.
    vec3 color;
    float visibility0 = 1.0;
    float shadow0 = 1.0;  // light 0's shadow-map visibility alone (without parallax self-shadowing)
#if SHADING_MODEL == SHADING_CONSTANT
    color = ALBEDO;
#else
#if SHADING_MODEL == SHADING_GOURAUD
    color = v_ambient;
#else
    color = u_ambient * ALBEDO;
#if HAS_OCCLUSION_MAP
    color *= occlusion;
#endif
#endif
    for (int i = 0; i < MAX_LIGHTS; ++i) {
        if (i >= u_light_count) break;
        vec3 l = u_light_dir[i];
        float vis = 1.0;
#if HAS_SHADOWS
        int slot = u_light_shadow_slot[i];
        if (slot >= 0) vis *= shadowVisibility(slot, p, ng, l);
#endif
        if (i == 0) shadow0 = vis;
#if PARALLAX_MODE > 0 && PARALLAX_SELF_SHADOW
        vis *= parallaxSelfShadow(l, uv, z_hit);
#endif
        if (i == 0) visibility0 = vis;
#if SHADING_MODEL == SHADING_GOURAUD
        color += vis * v_direct[i];
#else
        color += vis * blinnPhongAlbedo(n, l, v, u_light_color[i], ALBEDO);
#endif
    }
#endif

#if HAS_REFLECTION
    vec3 r = reflect(-v, n);
    vec3 environment = textureLod(u_environment, r, u_env_lod).rgb;
#if HAS_OCCLUSION_MAP
    environment *= occlusion;
#endif
    color = mix(color, environment, u_reflectivity);
#endif

#if DEBUG_VIEW == 1
    color = n * 0.5 + 0.5;
#elif DEBUG_VIEW == 2
    color = g_T * 0.5 + 0.5;
#elif DEBUG_VIEW == 3
    color = vec3(uv, 0.0);
#elif DEBUG_VIEW == 4
#if SHADING_MODEL == SHADING_CONSTANT && HAS_SHADOWS
    if (u_light_count > 0 && u_light_shadow_slot[0] >= 0)
        visibility0 = shadowVisibility(u_light_shadow_slot[0], p, ng, u_light_dir[0]);
#endif
    color = vec3(visibility0);
#elif DEBUG_VIEW == 5
    color = ALBEDO;
#endif

    o_color = vec4(color, 1.0);
#if DEFERRED_PASS == 2
    o_id = gid;
#else
    o_id = u_object_id;
#endif
    o_normal = vec4(n, shadow0);
#endif  // DEFERRED_PASS != 1
}
