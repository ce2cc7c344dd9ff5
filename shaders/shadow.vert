// shadow.vert — depth-only pass of a directional light (orthographic light view-projection).
in vec3 in_position;
uniform mat4 u_light_mvp;   // object -> light clip space

void main() {
    gl_Position = u_light_mvp * vec4(in_position, 1.0);
}
