// mesh.vert — the one vertex shader of every mesh variant (asset and ground receiver).
#include "common.glsl"

in vec3 in_position;   // object (local) coordinates
in vec3 in_normal;     // unit vertex normal
#if HAS_UV
in vec2 in_uv;         // origin lower-left
#endif
#if HAS_TANGENTS
in vec4 in_tangent;    // MikkTSpace xyz + bitangent sign w
#endif
#if HAS_VERTEX_COLOR
in vec3 in_color;      // linear RGB albedo
#endif

uniform mat4 u_model;          // object -> render space
uniform mat4 u_view_proj;      // render space -> clip

out vec3 v_position;   // render space
out vec3 v_normal;     // world-oriented, NOT normalised: interpolated as the baker assumed
out vec2 v_uv;
out vec4 v_tangent;    // xyz world-oriented (not normalised), w = sign (constant per triangle)
#if HAS_VERTEX_COLOR
out vec3 v_color;      // linear RGB albedo
#endif
#if SHADING_MODEL == SHADING_GOURAUD
out vec3 v_ambient;                 // per-vertex ambient term
out vec3 v_direct[MAX_LIGHTS];      // per-vertex direct term of each light (shadowed per pixel)
#endif

void main() {
    vec4 p = u_model * vec4(in_position, 1.0);
    v_position = p.xyz;
    v_normal = u_normal_matrix * in_normal;
#if HAS_UV
    v_uv = in_uv;
#else
    v_uv = vec2(0.0);
#endif
#if HAS_TANGENTS
    v_tangent = vec4(mat3(u_model) * in_tangent.xyz, in_tangent.w);
#else
    v_tangent = vec4(0.0);
#endif
#if HAS_VERTEX_COLOR
    v_color = in_color;
#endif
#if SHADING_MODEL == SHADING_GOURAUD
    vec3 n = normalize(v_normal);
    vec3 v = normalize(u_camera_pos - v_position);
    v_ambient = u_ambient * u_diffuse;
    for (int i = 0; i < MAX_LIGHTS; ++i) {
        v_direct[i] = i < u_light_count ? blinnPhong(n, u_light_dir[i], v, u_light_color[i]) : vec3(0.0);
    }
#endif
    gl_Position = u_view_proj * p;
}
