<!-- A two-sided gold rough conductor (anisotropic GGX): both faces reflect. -->
<bsdf type="twosided">
    <bsdf type="roughconductor">
        <string name="material" value="Au"/>
        <string name="distribution" value="ggx"/>
        <float name="alpha_u" value="0.15"/>
        <float name="alpha_v" value="0.35"/>
    </bsdf>
</bsdf>
