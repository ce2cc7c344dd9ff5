// common.glsl — shared by mesh.vert and mesh.frag (pulled in by validator/render.py's #include).
//
// The Python side prepends "#version 330 core" and one #define per variant key, all of them
// always present with an integer value (see validator/scene.py Effects.defines and
// validator/render.py variant_defines):
//   SHADING_MODEL            0 constant | 1 flat | 2 gouraud | 3 phong
//   HAS_UV, HAS_TANGENTS     vertex attributes present (from the mesh)
//   HAS_NORMAL_MAP           0 | 1,  NORMAL_MAP_OBJECT_SPACE 0 (MikkTSpace) | 1 (object space)
//   HAS_SHADOWS              0 | 1,  SHADOW_MAP_COUNT 0..MAX_SHADOW_MAPS,  PCF_KERNEL 1 | 3 | 5
//   PARALLAX_MODE            0 none | 1 offset | 2 steep | 3 occlusion (POM),  PARALLAX_SELF_SHADOW 0 | 1
//   HAS_REFLECTION           0 | 1
//   HAS_BASE_COLOR_MAP       0 | 1  linear albedo texture at the uvs replaces u_diffuse (from the material)
//   HAS_OCCLUSION_MAP        0 | 1  occlusion texture scaling the ambient / environment terms (material)
//   HAS_VERTEX_COLOR         0 | 1  linear per-vertex albedo replaces u_diffuse (from the mesh)
//   DEBUG_VIEW               0 off | 1 normals | 2 tangents | 3 uv | 4 shadow | 5 albedo
//   DEFERRED_PASS            0 forward | 1 surface (G-buffer) | 2 lighting (see mesh.frag)
//   MAX_LIGHTS               size of the light uniform arrays
//
// Spaces: "render space" = world minus a per-draw origin (the asset's bbox centre, subtracted in
// float64 on the CPU) so float32 positions stay small; directions are the same as world.

#define SHADING_CONSTANT 0
#define SHADING_FLAT 1
#define SHADING_GOURAUD 2
#define SHADING_PHONG 3

uniform vec3 u_diffuse;           // linear RGB albedo
uniform vec3 u_specular;          // Blinn-Phong specular colour
uniform float u_shininess;        // Blinn-Phong exponent
uniform vec3 u_ambient;           // ambient radiance (times albedo)

uniform int u_light_count;                  // active lights (<= MAX_LIGHTS)
uniform vec3 u_light_dir[MAX_LIGHTS];       // unit, towards the light
uniform vec3 u_light_color[MAX_LIGHTS];     // radiance
uniform vec3 u_camera_pos;                  // render space
uniform mat3 u_normal_matrix;               // inverse transpose of the model matrix's 3x3

// v / |v|, or `fallback` where v is (numerically) zero: no NaN reaches the image.
vec3 safeNormalize(vec3 v, vec3 fallback) {
    float l2 = dot(v, v);
    return l2 > 1e-30 ? v * inversesqrt(l2) : fallback;
}

// Diffuse and specular radiance of one directional light for unit n, l, v (Blinn 1977), with the
// linear diffuse albedo `albedo`.
vec3 blinnPhongAlbedo(vec3 n, vec3 l, vec3 v, vec3 light_color, vec3 albedo) {
    float ndl = dot(n, l);
    if (ndl <= 0.0) return vec3(0.0);
    vec3 h = safeNormalize(l + v, n);   // l = -v (light straight behind the eye ray) has no half vector
    float spec = u_shininess > 0.0 ? pow(max(dot(n, h), 0.0), u_shininess) : 1.0;
    return light_color * (albedo * ndl + u_specular * spec);
}

// The same with the material's constant albedo u_diffuse.
vec3 blinnPhong(vec3 n, vec3 l, vec3 v, vec3 light_color) {
    return blinnPhongAlbedo(n, l, v, light_color, u_diffuse);
}
