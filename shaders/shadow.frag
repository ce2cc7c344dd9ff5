// shadow.frag — depth only: the depth attachment is the output (bias comes from glPolygonOffset).
void main() {
}
